"""Nothing lost, nothing silently wrong: concurrent writers of one output, checksums of the
artifacts pamae writes and reads, --overwrite of pamae's own outputs only."""

from __future__ import annotations

import os
import threading

import pytest
import torch
from _policy_data import make_stores, run_train, tiny_config

import pamae.training.loop as loop
from pamae.atomic import OutputBusyError, atomic_file, lock_path, output_lock

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("integrity")
    demos, labels = make_stores(root, count=1, image_size=32)
    config = tiny_config(root / "config.yaml", pretrain_steps=2, finetune_steps=2, checkpoint_every=2)
    return {"root": root, "demos": demos, "labels": labels, "config": config}


def pretrain(tiny, out, *extra):
    run_train(tiny["config"], "pretrain", "pi0", out, tiny["demos"], None, None, *extra)


def run_files(out):
    return sorted(p.name for p in out.iterdir())


# --- concurrent writers ---------------------------------------------------------------------


def test_a_second_writer_of_an_output_is_refused_naming_the_holder(tmp_path):
    out = tmp_path / "table.csv"
    with output_lock(out):
        assert lock_path(out).read_text().strip() == str(os.getpid())
        refused = []

        def other_writer():
            try:
                with atomic_file(out, overwrite=True) as tmp:
                    tmp.write_text("theirs")
            except OutputBusyError as err:
                refused.append(str(err))

        thread = threading.Thread(target=other_writer)
        thread.start()
        thread.join()
        with atomic_file(out) as tmp:  # the holder itself may write (re-entrant)
            tmp.write_text("mine")
    assert len(refused) == 1 and f"pid {os.getpid()}" in refused[0] and "table.csv" in refused[0]
    assert out.read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.csv"]  # the lock file is gone


def test_a_lock_file_left_by_a_killed_writer_is_taken_over(tmp_path):
    """flock dies with its holder: a leftover lock file (here naming a pid that is not running)
    does not block the next writer."""
    out = tmp_path / "table.csv"
    lock_path(out).write_text("999999999\n")
    with atomic_file(out) as tmp:
        tmp.write_text("x")
    assert out.read_text() == "x" and not lock_path(out).exists()


def test_two_overlapping_overwrites_of_a_run_leave_one_complete_run(tiny, monkeypatch):
    """The first --overwrite holds OUT while it trains; the second, started meanwhile, is
    refused before it removes or stages anything; the first then completes its run."""
    out = tiny["root"] / "run"
    pretrain(tiny, out)
    first_files = run_files(out)
    started, proceed = threading.Event(), threading.Event()
    real_setup = loop.setup_pretrain

    def slow_setup(*args, **kwargs):
        started.set()
        assert proceed.wait(60)
        return real_setup(*args, **kwargs)

    monkeypatch.setattr(loop, "setup_pretrain", slow_setup)
    errors = []

    def first():
        try:
            pretrain(tiny, out, "--overwrite")
        except BaseException as err:  # noqa: BLE001 - reported by the assertion below
            errors.append(err)

    writer = threading.Thread(target=first)
    writer.start()
    assert started.wait(60)
    staged = [p.name for p in out.parent.iterdir() if p.name.startswith(".run.partial-")]
    assert len(staged) == 1 and staged[0].startswith(f".run.partial-{os.getpid()}-")
    busy = rf"run is being written by another pamae process \(pid {os.getpid()}"
    with pytest.raises(OutputBusyError, match=busy):
        pretrain(tiny, out, "--overwrite")
    assert run_files(out) == first_files  # the old run untouched meanwhile
    proceed.set()
    writer.join(120)
    assert not errors
    assert run_files(out) == first_files
    assert {"model.pt", "last.pt", "config.yaml", "losses.csv"} <= set(first_files)
    assert sorted(p.name for p in out.parent.iterdir() if p.name.startswith(".run")) == []


def test_a_killed_overwrite_is_resumed_from_its_staging_directory(tiny, monkeypatch, capsys):
    out = tiny["root"] / "resumed"
    pretrain(tiny, out)
    real_save = loop.save_checkpoint

    def save_then_die(path, payload):
        real_save(path, payload)
        raise KeyboardInterrupt("killed after the first checkpoint")

    monkeypatch.setattr(loop, "save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        pretrain(tiny, out, "--overwrite", "--until", "1")
    monkeypatch.setattr(loop, "save_checkpoint", real_save)
    (left,) = [p for p in out.parent.iterdir() if p.name.startswith(".resumed.partial-")]
    assert (left / "last.pt").exists()
    pretrain(tiny, out, "--overwrite")
    assert "resuming" in capsys.readouterr().err
    assert (out / "model.pt").exists() and not left.exists()
    assert [p for p in out.parent.iterdir() if p.name.startswith(".resumed")] == []
