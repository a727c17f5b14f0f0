"""Nothing lost, nothing silently wrong: concurrent writers of one output, checksums of the
artifacts pamae writes and reads, --overwrite of pamae's own outputs only."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from _policy_data import make_stores, run_train, tiny_config

import pamae.evaluation.eval as eval_module
import pamae.models.policy as policy_module
import pamae.training.loop as loop
from pamae import cli
from pamae.common import atomic
from pamae.common.atomic import (
    OutputBusyError,
    atomic_file,
    check_file_outputs,
    lock_path,
    output_lock,
    parquet_step,
)
from pamae.data.dataset import DemoData, source_fingerprint
from pamae.data.labels import demos_fingerprint, is_label_file, write_labels
from pamae.data.render import render_store
from pamae.data.store import (
    DATA_FILE,
    EPISODES_FILE,
    INFO_FILE,
    STATS_FILE,
    TASKS_FILE,
    StoreError,
    file_record,
    read_store,
)
from pamae.models.checkpoint import CheckpointError, load_checkpoint
from pamae.models.policy import load_policy
from pamae.training.context import ContextCache, load_cache, save_cache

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


def test_a_file_system_without_locks_is_written_unlocked_with_a_warning(tmp_path, monkeypatch, capsys):
    def no_flock(fd, operation):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(atomic.fcntl, "flock", no_flock)
    with atomic_file(tmp_path / "table.csv") as tmp:
        tmp.write_text("x")
    assert (tmp_path / "table.csv").read_text() == "x" and not lock_path(tmp_path / "table.csv").exists()
    assert "does not support file locks (No locks available)" in capsys.readouterr().err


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


# --- checksums: checkpoints ------------------------------------------------------------------


def flip_inside_largest_tensor(checkpoint, count: int = 64) -> None:
    """XOR `count` bytes in the middle of the largest tensor's storage in a torch zip file
    (stored uncompressed, and torch.load checks no CRC)."""
    with zipfile.ZipFile(checkpoint) as archive:
        entry = max((i for i in archive.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    raw = bytearray(checkpoint.read_bytes())
    name_length, extra_length = struct.unpack("<HH", raw[entry.header_offset + 26 : entry.header_offset + 30])
    start = entry.header_offset + 30 + name_length + extra_length + entry.file_size // 2
    for i in range(start, start + min(count, entry.file_size // 4)):
        raw[i] ^= 0x5A
    checkpoint.write_bytes(bytes(raw))


def test_a_flipped_tensor_in_a_checkpoint_is_refused_naming_the_file(tiny, tmp_path):
    out = tiny["root"] / "pre_ckpt"
    if not out.exists():
        pretrain(tiny, out)
    damaged = tmp_path / "model.pt"
    shutil.copy(out / "model.pt", damaged)
    flip_inside_largest_tensor(damaged)
    assert torch.load(damaged, weights_only=True)["step"] == 2  # torch itself loads it silently
    with pytest.raises(
        CheckpointError, match=rf"checkpoint {damaged} is corrupt: the content of '(model|optimizer)'"
    ):
        load_checkpoint(damaged)
    with pytest.raises(CheckpointError, match="is corrupt"):
        load_policy(damaged)
    data = load_checkpoint(out / "model.pt")  # the intact one loads, and its digests are recorded
    assert set(data["digests"]) == set(data) - {"digests"}


# --- checksums: stores, labels, the context cache's key --------------------------------------


def overwrite_middle(path, count: int = 1000) -> None:
    """Overwrite `count` bytes in the middle of a file, its size unchanged (the probe's damage)."""
    raw = bytearray(path.read_bytes())
    middle = len(raw) // 2
    raw[middle : middle + count] = bytes(b ^ 0xFF for b in raw[middle : middle + count])
    path.write_bytes(bytes(raw))


def copy_store(tiny, tmp_path):
    store = tmp_path / "demos"
    shutil.copytree(tiny["demos"][0], store)
    return store


def test_a_damaged_store_data_file_is_refused_by_every_reader(tiny, tmp_path):
    store = copy_store(tiny, tmp_path)
    info = json.loads((store / INFO_FILE).read_text())
    record = info["pamae_files"][str(DATA_FILE)]
    assert record["bytes"] == (store / DATA_FILE).stat().st_size and len(record["sha256"]) == 64
    assert set(info["pamae_files"]) == {str(DATA_FILE), str(EPISODES_FILE), str(TASKS_FILE), str(STATS_FILE)}
    read_store(store)  # intact: read (and verified once)
    overwrite_middle(store / DATA_FILE)
    damaged = rf"{store / DATA_FILE} is damaged: its sha256 is \w+\.\.\., .*info.json recorded \w+\.\.\."
    with pytest.raises(StoreError, match=damaged):
        read_store(store)
    with pytest.raises(StoreError, match=damaged):
        DemoData([store], load_images=True)
    with pytest.raises(StoreError, match=damaged):
        demos_fingerprint(store)  # what label and render read
    with pytest.raises(StoreError, match=damaged):
        render_store(store, tmp_path / "rendered", 32)
    (store / DATA_FILE).write_bytes((store / DATA_FILE).read_bytes()[:-10])
    with pytest.raises(StoreError, match=rf"{store / DATA_FILE} is damaged: it holds \d+ bytes, .* recorded"):
        read_store(store)


def test_a_pyarrow_read_error_names_the_file(tiny, tmp_path):
    """A store without recorded checksums (an older pamae's) is read unverified; pyarrow's own
    error about the damaged page then names the file."""
    store = copy_store(tiny, tmp_path)
    info = json.loads((store / INFO_FILE).read_text())
    del info["pamae_files"]
    (store / INFO_FILE).write_text(json.dumps(info))
    overwrite_middle(store / DATA_FILE, count=20000)
    with pytest.raises(StoreError, match=rf"{store / DATA_FILE}"):
        DemoData([store], load_images=True)


def test_the_context_cache_key_changes_with_the_image_data(tiny, tmp_path):
    """The key of a store's context-cache file covers its images: a store whose images differ
    (and nothing else) gets another key, so fine-tuning never reads the contexts of other images."""
    store = copy_store(tiny, tmp_path)
    before = source_fingerprint(store)
    assert before == source_fingerprint(tiny["demos"][0])
    table = pq.read_table(store / DATA_FILE)
    key = "observation.images.wrist"
    column = table.column(key).combine_chunks()
    images = column.field("bytes").to_pylist()
    images[0] = images[1]  # one image of one frame changed, nothing else
    changed = pa.StructArray.from_arrays(
        [pa.array(images, pa.binary()), column.field("path")], fields=list(column.type)
    )
    pq.write_table(table.set_column(table.column_names.index(key), key, changed), store / DATA_FILE)
    info = json.loads((store / INFO_FILE).read_text())
    if "pamae_files" in info:  # as `pamae render` would have recorded it
        info["pamae_files"][str(DATA_FILE)] = file_record(store / DATA_FILE)
        (store / INFO_FILE).write_text(json.dumps(info, indent=1, sort_keys=True))
    assert read_store(store).frames[key][0] == images[1]
    assert source_fingerprint(store) != before


def test_a_damaged_label_file_is_refused(tiny, tmp_path):
    labels = tmp_path / "labels.parquet"
    frames = pd.read_parquet(tiny["labels"][0])
    frames.loc[3, "phase"] = 2 - frames.loc[3, "phase"]  # another value, the store's fingerprint kept
    table = pa.Table.from_pandas(frames, preserve_index=False)
    table = table.replace_schema_metadata(pq.read_schema(tiny["labels"][0]).metadata)
    pq.write_table(table, labels)
    with pytest.raises(StoreError, match=rf"{labels} is damaged: the sha256 of its values"):
        DemoData(tiny["demos"], [labels])


def test_a_damaged_context_cache_file_is_refused(tmp_path):
    generator = torch.Generator().manual_seed(0)
    cache = ContextCache(torch.randn(40, 5, 16, generator=generator), torch.ones(40, 5, dtype=torch.bool))
    path = tmp_path / "context-abc-def.pt"
    save_cache(path, cache)
    torch.testing.assert_close(load_cache(path, 40).context, cache.context)
    flip_inside_largest_tensor(path)
    with pytest.raises(ValueError, match=rf"context cache {path} is damaged: .*delete it to recompute it"):
        load_cache(path, 40)


# --- --overwrite replaces only pamae's own outputs --------------------------------------------


def test_label_overwrite_refuses_a_file_pamae_did_not_write(tiny, tmp_path, capsys):
    mine = tmp_path / "afile.txt"
    mine.write_text("my notes")
    argv = ["label", "--scale", "smoke", "--demos", str(tiny["demos"][0]), "--out", str(mine), "--overwrite"]
    assert cli.main(argv) == 1
    assert "refuses to replace" in capsys.readouterr().err and "not a phase label file" in str(
        pytest.raises(ValueError, check_file_outputs, [mine], True, is_label_file, "a phase label file").value
    )
    assert mine.read_text() == "my notes"
    ours = tmp_path / "labels.parquet"
    shutil.copy(tiny["labels"][0], ours)
    assert is_label_file(ours) and parquet_step(ours) == "label"
    labels = pd.read_parquet(ours)
    write_labels(labels, ours, tiny["demos"][0], overwrite=True)  # its own file: replaced
    with pytest.raises(ValueError, match="is not a phase label file written by pamae"):
        write_labels(labels, mine, tiny["demos"][0], overwrite=True)
    assert mine.read_text() == "my notes"


def eval_argv(policy, out, routing, *extra):
    argv = ["eval", "--scale", "smoke", "--policy", str(policy), "--method", "pi0", "--task", "drawer_cycle"]
    return [*argv, "--seed", "0", "--out", str(out), "--routing-out", str(routing), *extra]


@pytest.fixture
def no_rollouts(monkeypatch):
    """Evaluation that fails the test if it starts a rollout."""

    def refuse(*args, **kwargs):
        raise AssertionError("a rollout started before the outputs were checked")

    monkeypatch.setattr(eval_module, "evaluate", refuse)
    monkeypatch.setattr(policy_module, "load_policy", refuse)


def test_eval_checks_its_outputs_before_the_first_rollout(tmp_path, capsys, no_rollouts):
    policy = tmp_path / "model.pt"
    policy.write_bytes(b"")
    mine = tmp_path / "afile2.txt"
    mine.write_text("my results")
    assert cli.main(eval_argv(policy, mine, tmp_path / "r.parquet", "--overwrite")) == 1
    assert "afile2.txt: it is not an evaluation table written by pamae" in capsys.readouterr().err
    assert mine.read_text() == "my results"
    folder = tmp_path / "folder"
    folder.mkdir()
    assert cli.main(eval_argv(policy, folder, tmp_path / "r.parquet", "--overwrite")) == 1
    assert f"{folder}: is a folder; expected a file to write" in capsys.readouterr().err
    assert cli.main(eval_argv(policy, tmp_path / "e.parquet", tmp_path / "e.parquet")) == 1
    assert "are the same file" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile2.txt", "folder", "model.pt"]


def test_the_episodes_and_routing_tables_are_written_together_or_not_at_all(tmp_path, monkeypatch):
    out, routing = tmp_path / "e.parquet", tmp_path / "r.parquet"
    old = pd.DataFrame({"success": [True]})
    eval_module.write_tables({routing: old, out: old}, overwrite=False)
    assert parquet_step(out) == parquet_step(routing) == "eval"
    real_replace = os.replace

    failed = []

    def replace_failing_on_the_episodes(src, dst):
        if Path(dst) == out and not failed:  # publishing the new episodes table (routing's is done)
            failed.append(src)
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace_failing_on_the_episodes)
    new = pd.DataFrame({"success": [False, False]})
    with pytest.raises(OSError, match="No space left"):
        eval_module.write_tables({routing: new, out: new}, overwrite=True)
    monkeypatch.setattr(os, "replace", real_replace)
    assert pd.read_parquet(out).equals(old) and pd.read_parquet(routing).equals(old)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.parquet", "r.parquet"]


# --- a job dies with its Snakemake -----------------------------------------------------------

JOB = """
import os, sys, time
from pamae.cli import stop_with_snakemake
watched = stop_with_snakemake(grace_s=60)
open(sys.argv[1] + ".tmp", "w").write(f"{os.getpid()} {watched}")
os.replace(sys.argv[1] + ".tmp", sys.argv[1])
try:
    time.sleep(60)
except KeyboardInterrupt:
    open(sys.argv[2], "w").write("interrupted")
"""
FAKE_SNAKEMAKE = """
import subprocess, sys, time
job, started, ended = sys.argv[1:4]
subprocess.Popen(["bash", "-c", f"{sys.executable} {job} {started} {ended}; true"])  # a job's shell
time.sleep(60)
"""


def wait_for(path, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while not path.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    return path.exists()


@pytest.mark.skipif(not hasattr(os, "pidfd_open") or not Path("/proc").is_dir(), reason="Linux only")
def test_a_step_started_by_snakemake_stops_when_snakemake_is_killed(tmp_path):
    """kill -9 of Snakemake: its job (a grandchild, behind the job's shell) interrupts itself."""
    (tmp_path / "job.py").write_text(JOB)
    (tmp_path / "snakemake").write_text(FAKE_SNAKEMAKE)
    started, ended = tmp_path / "started", tmp_path / "ended"
    fake = subprocess.Popen(
        [sys.executable, str(tmp_path / "snakemake"), *map(str, (tmp_path / "job.py", started, ended))]
    )
    try:
        assert wait_for(started, 60)
        _, watched = started.read_text().split()
        assert watched == str(fake.pid)  # found through the shell between them
        fake.kill()  # kill -9
        fake.wait()
        assert wait_for(ended, 120) and ended.read_text() == "interrupted"  # slow on a loaded machine
    finally:
        fake.kill()
        if started.exists() and not ended.exists():
            with contextlib.suppress(ProcessLookupError):
                os.kill(int(started.read_text().split()[0]), signal.SIGKILL)


def test_a_step_started_otherwise_watches_nothing():
    assert cli.stop_with_snakemake() is None  # pytest's ancestors are not Snakemake
