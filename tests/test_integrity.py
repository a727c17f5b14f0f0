"""Nothing lost, nothing silently wrong: concurrent writers of one output, checksums of the
artifacts pamae writes and reads, --overwrite of pamae's own outputs only."""

from __future__ import annotations

import contextlib
import errno
import hashlib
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

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from _policy_data import make_stores, run_train, tiny_config

import pamae.evaluation.eval as eval_module
import pamae.evaluation.references as references_module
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
from pamae.common.config import REPO_ROOT
from pamae.common.features import ENV_STATE_DIM
from pamae.common.table_digest import CONTENT_KEY, TableError, table_digest, write_table
from pamae.data.dataset import DemoData, source_fingerprint
from pamae.data.demo_summary import summarize_task
from pamae.data.env_state import ENV_STATE_KEY, read_env_state, write_env_state
from pamae.data.labels import demos_fingerprint, is_label_file, read_label_table, write_labels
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
from pamae.evaluation.video import read_tables, routing_beside
from pamae.models.checkpoint import CheckpointError, load_checkpoint
from pamae.models.policy import load_policy
from pamae.reporting.tables import load_tables
from pamae.reporting.validation_report import run_tables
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


def eval_episodes(method: str = "pamae_pi0") -> pd.DataFrame:
    """Episode rows in `pamae eval`'s columns (strings, booleans, integers, floats)."""
    return pd.DataFrame(
        {
            "method": method,
            "task": "shelf_insert",
            "seed": 0,
            "trial": [0, 1, 2],
            "env_seed": [4000, 4001, 4002],
            "success": [True, False, False],
            "steps": [40, 60, 60],
            "failure": ["", "", "MuJoCo warning: 1 x bad qacc"],
            "progress": [1.0, 0.25, 0.5],
            "action_noise": 0.0,
            "forced_experts": "",
        }
    )


def eval_chunks(weights: bool = True) -> pd.DataFrame:
    """Routing rows in `pamae eval`'s columns: lists of floats, null weights for a policy
    without a router."""
    return pd.DataFrame(
        {
            "method": "pamae_pi0" if weights else "pi0",
            "task": "shelf_insert",
            "seed": 0,
            "trial": [0, 0, 1],
            "env_seed": [4000, 4000, 4001],
            "chunk": [0, 1, 0],
            "start": [0, 5, 0],
            "weights": [[0.7, 0.3], [0.1, 0.9], [0.5, 0.5]] if weights else [None, None, None],
            "dominant_expert": [0, 1, 0] if weights else [-1, -1, -1],
            "gripper": [1.0, 0.4, 1.0],
            "eef_pos": [[0.1, 0.2, 0.3], [0.1, 0.2, 0.25], [0.0, 0.2, 0.3]],
            "phase": [0, 1, 0],
        }
    )


@pytest.fixture
def eval_files(tmp_path):
    """Evaluation tables as `pamae eval` and `pamae reference` write them: {kind: path}."""
    episodes = tmp_path / "eval" / "shelf_insert.parquet"
    routing = episodes.with_suffix(".routing.parquet")
    eval_module.write_tables({routing: eval_chunks(), episodes: eval_episodes()}, overwrite=False)
    pi0 = tmp_path / "pi0" / "shelf_insert.parquet"
    pi0_routing = pi0.with_suffix(".routing.parquet")
    eval_module.write_tables({pi0_routing: eval_chunks(False), pi0: eval_episodes("pi0")}, overwrite=False)
    reference = tmp_path / "references" / "shelf_insert.parquet"
    references_module.write_reference_table(eval_episodes("expert"), reference, overwrite=False)
    return {
        "episodes": episodes,
        "routing": routing,
        "pi0": pi0,
        "pi0_routing": pi0_routing,
        "reference": reference,
    }


def edit_value(path: Path, column: str, row: int, value) -> None:
    """Rewrite `path` with one value changed and its metadata (the recorded digest) kept:
    damage that Parquet itself does not notice."""
    table = pq.read_table(path)
    index = table.schema.get_field_index(column)
    values = table.column(column).to_pylist()
    assert values[row] != value
    values[row] = value
    field = table.schema.field(index)
    edited = table.set_column(index, field, pa.array(values, field.type))
    pq.write_table(edited.replace_schema_metadata(table.schema.metadata), path)


def test_evaluation_tables_record_the_digest_of_their_values_and_load_unchanged(eval_files, capsys):
    for kind, path in eval_files.items():  # every file pamae wrote
        table = pq.read_table(path)
        assert table.schema.metadata[CONTENT_KEY].decode() == table_digest(table), kind
    for kind, frame in (
        ("episodes", eval_episodes()),
        ("routing", eval_chunks()),
        ("pi0_routing", eval_chunks(False)),
        ("reference", eval_episodes("expert")),
    ):
        loaded = load_tables([eval_files[kind]])
        assert loaded.drop(columns=["weights", "eef_pos"], errors="ignore").equals(
            frame.drop(columns=["weights", "eef_pos"], errors="ignore")
        ), kind
        if "eef_pos" in frame:
            assert [list(v) for v in loaded["eef_pos"]] == frame["eef_pos"].tolist()
    assert read_tables([eval_files["episodes"]], "shelf_insert", "pamae_pi0")["trial"].tolist() == [0, 1, 2]
    assert len(routing_beside(eval_files["episodes"])) == 3
    assert "warning" not in capsys.readouterr().err


@pytest.mark.parametrize(
    ("kind", "column", "value"),
    [
        ("episodes", "success", True),  # a failure read as a success
        ("episodes", "failure", "ok"),
        ("routing", "weights", [0.3, 0.7]),
        ("routing", "dominant_expert", 3),
        ("pi0_routing", "eef_pos", [0.1, 0.2]),  # a list one number shorter
        ("reference", "progress", 0.75),
    ],
)
def test_an_edited_evaluation_table_is_refused_by_every_reader(eval_files, kind, column, value):
    path = eval_files[kind]
    edit_value(path, column, 1, value)
    damaged = rf"{path} is damaged: the sha256 of its values is \w+\.\.\., it recorded \w+\.\.\."
    step = "reference" if kind == "reference" else "eval"
    with pytest.raises(TableError, match=damaged + rf".*run `pamae {step}` again"):
        load_tables([path])  # report, method-summary, competence, figures
    if kind == "episodes":
        with pytest.raises(TableError, match=damaged):
            read_tables([path], "shelf_insert", "pamae_pi0")  # video
    if kind == "routing":
        with pytest.raises(TableError, match=damaged):
            routing_beside(eval_files["episodes"])  # video's routing


def test_the_report_commands_refuse_an_edited_table_naming_it(eval_files, tmp_path, capsys):
    edit_value(eval_files["episodes"], "steps", 2, 59)
    argv = ["method-summary", "--scale", "smoke", "--episodes", str(eval_files["episodes"])]
    assert cli.main([*argv, "--out", str(tmp_path / "summary.csv")]) == 1
    assert f"{eval_files['episodes']} is damaged" in capsys.readouterr().err
    assert not (tmp_path / "summary.csv").exists()
    edit_value(eval_files["reference"], "success", 0, False)
    argv = [
        "report",
        "--scale",
        "smoke",
        "--episodes",
        str(eval_files["pi0_routing"]).replace(".routing", ""),
    ]
    argv += ["--routing", str(eval_files["pi0_routing"]), "--references", str(eval_files["reference"])]
    assert cli.main([*argv, "--paper", str(REPO_ROOT / "reports" / "paper"), "--out-dir", str(tmp_path)]) == 1
    assert f"{eval_files['reference']} is damaged" in capsys.readouterr().err
    assert not (tmp_path / "table1.csv").exists()


def test_an_evaluation_table_without_a_digest_is_read_with_a_warning(tmp_path, capsys):
    """A table of an older pamae (no digest) is read, unverified, with one warning that names
    it and the step that adds the digest."""
    old = tmp_path / "old.parquet"
    table = pa.Table.from_pandas(eval_episodes(), preserve_index=False)
    pq.write_table(atomic.with_step(table, "eval"), old)
    assert load_tables([old]).equals(eval_episodes())
    assert load_tables([old]).equals(eval_episodes())
    err = capsys.readouterr().err
    assert err.count("warning") == 1
    assert f"{old} records no checksum of its values" in err and "rerun `pamae eval` to add one" in err


def test_the_digest_covers_values_lengths_and_nulls():
    def digest(**columns):
        return table_digest(pa.table(columns))

    assert digest(a=pa.array([[1.0, 2.0], [3.0]])) != digest(a=pa.array([[1.0], [2.0, 3.0]]))
    assert digest(s=pa.array(["ab", "c"])) != digest(s=pa.array(["a", "bc"]))
    assert digest(x=pa.array([1.0, None])) != digest(x=pa.array([1.0, 0.0]))
    assert digest(x=pa.array([1.0, None])) != digest(x=pa.array([None, 1.0]))
    assert digest(s=pa.array(["x", "y"])) == digest(s=pa.array(["x", "y"], pa.large_string()))
    assert digest(a=pa.array([1, 2])) != digest(b=pa.array([1, 2]))


def test_numbers_and_fixed_size_lists_hash_as_label_files_always_did():
    """The digest of columns without nulls of numbers and fixed-size lists is the one that label
    files (and store fingerprints) recorded before other column types had one."""
    table = pa.table(
        {
            "episode_index": pa.array([0, 0, 1], pa.int64()),
            "phase": pa.array([0, 1, 2], pa.int8()),
            "eef_pos": pa.array([[0.1, 0.2, 0.3]] * 3, pa.list_(pa.float32(), 3)),
        }
    )
    digest = hashlib.sha256()
    for key in table.column_names:  # the label files' digest as it was written
        column = table.column(key).combine_chunks()
        if pa.types.is_fixed_size_list(column.type):
            column = column.flatten()
        values = np.ascontiguousarray(column.to_numpy(zero_copy_only=False))
        digest.update(f"{key}:{values.dtype.str}:{len(values)};".encode())
        digest.update(values.tobytes())
    assert table_digest(table) == digest.hexdigest()


@pytest.fixture
def every_table(tiny, eval_files, tmp_path):
    """A file of every table kind pamae writes with a digest, with the reader that pamae
    uses for it: {kind: (path, read)}."""
    labels = tmp_path / "labels.parquet"
    shutil.copy(tiny["labels"][0], labels)
    demos = tiny["demos"][0]
    frames = read_store(demos, columns=["episode_index", "frame_index"]).frames
    env_state = tmp_path / "env_state.parquet"
    values = np.random.default_rng(0).normal(size=(len(frames), ENV_STATE_DIM)).astype(np.float32)
    write_env_state(frames.assign(**{ENV_STATE_KEY: list(values)}), env_state, demos)
    run = tmp_path / "methods" / "pi0" / "seed0" / "train"
    run.mkdir(parents=True)
    (run / "validation.csv").write_text("step,task,val_fm,frames\n6,all,0.5,4\n")
    validation = pd.DataFrame(
        {"task": "lid_open", "episode": [0, 0, 1, 1], "frame": [0, 1, 0, 1], "val_fm": [0.5, 0.4, 0.7, 0.6]}
    )
    with atomic_file(run / "validation_frames.parquet") as tmp:  # as the training loop writes it
        write_table(validation, tmp, "train")
    tables = {kind: (path, lambda path: load_tables([path])) for kind, path in eval_files.items()}
    return {
        **tables,
        "labels": (labels, read_label_table),
        "env_state": (env_state, lambda path: read_env_state(path, frames, demos)),
        "validation_frames": (run / "validation_frames.parquet", lambda path: run_tables(path.parent)),
    }


def test_every_table_kind_records_the_digest_of_its_values(every_table):
    for kind, (path, read) in every_table.items():
        table = pq.read_table(path)
        assert table.schema.metadata[CONTENT_KEY].decode() == table_digest(table), kind
        read(path)  # intact: read without a complaint


@pytest.mark.parametrize(
    "kind", ["episodes", "routing", "pi0_routing", "reference", "labels", "env_state", "validation_frames"]
)
def test_a_flipped_byte_in_a_table_is_refused_naming_it_or_changes_nothing(every_table, kind, capsys):
    """Bytes flipped, one at a time, across the column data of the file: every reader refuses
    the file, naming it, or the values read are the ones written (the byte was a statistic or
    padding), never other values. Some flips change values that Parquet reads without an error:
    only the digest refuses those."""
    path, read = every_table[kind]
    intact = path.read_bytes()
    written = pq.read_table(path)
    footer = len(intact) - 8 - int.from_bytes(intact[-8:-4], "little")  # column data ends there
    refused = {"is damaged": 0, "is not a readable Parquet file": 0}
    for offset in range(4, footer, max(1, footer // 80)):
        flipped = bytearray(intact)
        flipped[offset] ^= 0xFF
        path.write_bytes(flipped)
        try:
            read(path)
        except ValueError as err:
            assert str(path) in str(err), (offset, str(err))
            reason = next((r for r in refused if r in str(err)), None)
            assert reason is not None, (offset, str(err))
            refused[reason] += 1
        else:
            assert pq.read_table(path).equals(written), f"byte {offset}: other values read silently"
    path.write_bytes(intact)
    assert refused["is damaged"] > 0 and refused["is not a readable Parquet file"] > 0, refused
    assert "warning" not in capsys.readouterr().err


def test_a_damaged_label_file_is_refused_by_the_data_summary(tiny, every_table):
    path, _ = every_table["labels"]
    edit_value(path, "phase", 3, 2 - pq.read_table(path).column("phase")[3].as_py())
    with pytest.raises(StoreError, match=rf"{path} is damaged"):
        summarize_task(tiny["demos"][0], path)


def test_a_table_that_is_not_parquet_is_refused_naming_it(tmp_path):
    path = tmp_path / "episodes.parquet"
    path.write_bytes(b"PAR1 not a table")
    with pytest.raises(TableError, match=rf"{path} is not a readable Parquet file"):
        load_tables([path])
    with pytest.raises(TableError, match=rf"{tmp_path} is a directory"):
        load_tables([tmp_path])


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
try:  # before "started" is written: the interrupt may come at once after it
    open(sys.argv[1] + ".tmp", "w").write(f"{os.getpid()} {watched}")
    os.replace(sys.argv[1] + ".tmp", sys.argv[1])
    time.sleep(60)
except KeyboardInterrupt:  # written whole, then renamed: the test may read it the moment it exists
    open(sys.argv[2] + ".tmp", "w").write("interrupted")
    os.replace(sys.argv[2] + ".tmp", sys.argv[2])
"""
FAKE_SNAKEMAKE = """
import signal, subprocess, sys, time
job, started, ended, background = sys.argv[1:5]
if background == "1":  # as `nohup snakemake ... &` starts it: its jobs inherit SIGINT ignored
    signal.signal(signal.SIGINT, signal.SIG_IGN)
subprocess.Popen(["bash", "-c", f"{sys.executable} {job} {started} {ended}; true"])  # a job's shell
time.sleep(60)
"""


def wait_for(path, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while not path.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    return path.exists()


@pytest.mark.skipif(not hasattr(os, "pidfd_open") or not Path("/proc").is_dir(), reason="Linux only")
@pytest.mark.parametrize("background", [False, True], ids=["foreground", "sigint-ignored"])
def test_a_step_started_by_snakemake_stops_when_snakemake_is_killed(tmp_path, background):
    """kill -9 of Snakemake: its job (a grandchild, behind the job's shell) interrupts itself,
    also when it was started with SIGINT ignored (a Snakemake run in a background shell)."""
    (tmp_path / "job.py").write_text(JOB)
    (tmp_path / "snakemake").write_text(FAKE_SNAKEMAKE)
    started, ended = tmp_path / "started", tmp_path / "ended"
    arguments = (tmp_path / "job.py", started, ended, int(background))
    fake = subprocess.Popen([sys.executable, str(tmp_path / "snakemake"), *map(str, arguments)])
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
