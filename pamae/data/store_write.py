"""Writing a demonstration store (layout: pamae.data.store): features, per-feature statistics,
the episodes and tasks tables, every file hashed as it is written (info.json's `pamae_files`),
all into a temporary directory renamed into place only when complete.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pamae.common import atomic
from pamae.data.store import (
    CHUNKS_SIZE,
    CODEBASE_VERSION,
    DATA_FILE,
    DATA_FILES_SIZE_IN_MB,
    DATA_PATH,
    DIGEST,
    EPISODES_FILE,
    FILES_KEY,
    IMAGE_KEYS,
    IMAGE_NAMES,
    IMAGE_STATS_SAMPLES,
    IMAGE_TYPE,
    INFO_FILE,
    LEROBOT_EPISODE_COLUMNS,
    REQUIRED_EPISODE_COLUMNS,
    REQUIRED_FRAME_COLUMNS,
    STATS_FILE,
    STATS_KEYS,
    TASKS_FILE,
    VECTOR_KEYS,
    VIDEO_FILES_SIZE_IN_MB,
    StoreError,
    _decode,
    _is_image,
    is_store,
)


def feature_spec(frames: pd.DataFrame) -> dict:
    """LeRobot v3 `features` entry (dtype, shape, names) describing each frame column."""
    features = {}
    for column in frames.columns:
        value = frames[column].iloc[0]
        if _is_image(value):
            shape = list(_decode(value).shape)
            features[column] = {"dtype": "image", "shape": shape, "names": IMAGE_NAMES}
        elif isinstance(value, list | np.ndarray):
            array = np.asarray(value)
            features[column] = {"dtype": str(array.dtype), "shape": list(array.shape), "names": None}
        else:
            features[column] = {"dtype": str(np.asarray(value).dtype), "shape": [1], "names": None}
    return features


def _summary(values: np.ndarray, axis) -> dict:
    return {
        "mean": values.mean(axis),
        "std": values.std(axis),
        "min": values.min(axis),
        "max": values.max(axis),
        "q01": np.quantile(values, 0.01, axis=axis),
        "q99": np.quantile(values, 0.99, axis=axis),
    }


def frame_stats(frames: pd.DataFrame) -> dict:
    """Per-dimension statistics that normalizers need (z-score and quantile); for images,
    per-channel statistics in [0, 1] of shape (3, 1, 1) over an even sample of frames, as
    lerobot keeps them."""
    stats = {}
    for key in STATS_KEYS:
        if key not in frames.columns:
            continue
        values = np.asarray(
            np.stack(frames[key].to_numpy()) if key in VECTOR_KEYS else frames[key].to_numpy()
        )
        values = values.reshape(len(values), -1).astype(np.float64)
        stats[key] = {k: v.tolist() for k, v in _summary(values, 0).items()}
        stats[key]["count"] = [len(values)]
    for key in IMAGE_KEYS:
        if key not in frames.columns or len(frames) == 0:
            continue
        rows = np.unique(np.linspace(0, len(frames) - 1, min(len(frames), IMAGE_STATS_SAMPLES)).astype(int))
        images = np.stack([_decode(frames[key].iloc[r]) for r in rows]).astype(np.float64) / 255.0
        summary = _summary(images, (0, 1, 2))  # per channel
        stats[key] = {k: v.reshape(3, 1, 1).tolist() for k, v in summary.items()}
        stats[key]["count"] = [len(rows)]
    return stats


def _to_table(frame: pd.DataFrame) -> pa.Table:
    """pandas -> Arrow: vectors as fixed-size float lists, images as struct {bytes, path}."""
    arrays, names = [], []
    for column in frame.columns:
        values = frame[column].to_list()
        first = values[0] if values else None
        if isinstance(first, np.ndarray | list):
            dtype = np.float64 if np.asarray(first).dtype == np.float64 else np.float32
            rows = [np.asarray(v, dtype=dtype).ravel() for v in values]
            flat = pa.array(np.concatenate(rows))
            if len({len(row) for row in rows}) == 1:  # lerobot's fixed-shape feature
                arrays.append(pa.FixedSizeListArray.from_arrays(flat, len(rows[0])))
            else:
                offsets = pa.array(np.concatenate([[0], np.cumsum([len(row) for row in rows])]), pa.int32())
                arrays.append(pa.ListArray.from_arrays(offsets, flat))
        elif _is_image(first):
            paths = pa.nulls(len(values), type=pa.string())
            arrays.append(
                pa.StructArray.from_arrays([pa.array(values, pa.binary()), paths], fields=list(IMAGE_TYPE))
            )
        else:
            arrays.append(pa.array(frame[column].to_numpy()))
        names.append(column)
    return pa.Table.from_arrays(arrays, names=names)


def task_table(episodes: pd.DataFrame) -> pd.DataFrame:
    """meta/tasks.parquet: one row per distinct instruction, in order of first appearance."""
    ordered = episodes.sort_values("episode_index", kind="stable")["instruction"].astype(str)
    tasks = list(dict.fromkeys(ordered))
    return pd.DataFrame(
        {"task_index": np.arange(len(tasks), dtype=np.int64)}, index=pd.Index(tasks, name="task")
    )


def add_store_step_arguments(parser: argparse.ArgumentParser, out_help: str) -> None:
    """The arguments of a step that reads one demo store and writes one output (render, label)."""
    parser.add_argument("--demos", type=Path, required=True, help="store written by `pamae collect`")
    parser.add_argument("--out", type=Path, required=True, help=out_help)
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")


def atomic_directory(out_dir: Path, overwrite: bool = False):
    """`pamae.common.atomic.atomic_directory` for a store: --overwrite replaces only a store."""
    return atomic.atomic_directory(out_dir, overwrite, is_store, "a store")


class HashingSink(io.RawIOBase):
    """A write-only file that hashes what passes through it, so a file's digest costs no
    second read."""

    def __init__(self, file):
        super().__init__()
        self.file, self.digest, self.size = file, hashlib.new(DIGEST), 0

    def writable(self) -> bool:
        return True

    def write(self, data) -> int:
        written = self.file.write(data)
        self.digest.update(memoryview(data)[:written])
        self.size += written
        return written

    def tell(self) -> int:
        return self.size

    def record(self) -> dict:
        return {DIGEST: self.digest.hexdigest(), "bytes": self.size}


def write_hashed(path: Path, write) -> dict:
    """Call write(sink) on a hashing sink over `path`; returns the file's {sha256, bytes}."""
    with Path(path).open("wb") as file:
        sink = HashingSink(file)
        write(sink)  # pyarrow may close the sink; the file is closed by the with block
    return sink.record()


def write_store(
    out_dir: Path, info: dict, episodes: pd.DataFrame, frames: pd.DataFrame, overwrite: bool = False
) -> None:
    """Write a complete store atomically. `info` (which must give fps) gets lerobot's v3 keys
    added; the tasks table and every task_index are derived from the episodes' instructions,
    and the episodes get lerobot's `tasks`, chunk and file index columns."""
    missing = [c for c in REQUIRED_FRAME_COLUMNS if c not in frames.columns]
    if missing:
        raise StoreError(f"frames lack required columns {missing}")
    missing = [c for c in REQUIRED_EPISODE_COLUMNS if c not in episodes.columns]
    if missing:
        raise StoreError(f"episodes lack required columns {missing}")
    if "fps" not in info:
        raise StoreError(f"info for {out_dir} lacks fps (meta/info.json needs it)")
    tasks = task_table(episodes)
    episodes = episodes.copy()
    episodes["task_index"] = tasks.loc[episodes["instruction"].astype(str), "task_index"].to_numpy()
    episodes["tasks"] = [[str(text)] for text in episodes["instruction"]]
    for column in LEROBOT_EPISODE_COLUMNS[1:]:
        episodes[column] = np.zeros(len(episodes), dtype=np.int64)
    frames = frames.copy()
    task_of_episode = episodes.set_index("episode_index")["task_index"]
    if not frames["episode_index"].isin(task_of_episode.index).all():
        raise StoreError(f"frames of {out_dir} name episodes that the episodes table lacks")
    frames["task_index"] = frames["episode_index"].map(task_of_episode).to_numpy(np.int64)
    info = dict(info)
    info.setdefault("robot_type", None)
    info.update(
        codebase_version=CODEBASE_VERSION,
        total_episodes=int(len(episodes)),
        total_frames=int(len(frames)),
        total_tasks=int(len(tasks)),
        chunks_size=CHUNKS_SIZE,
        data_files_size_in_mb=DATA_FILES_SIZE_IN_MB,
        video_files_size_in_mb=VIDEO_FILES_SIZE_IN_MB,
        splits={"train": f"0:{len(episodes)}"},
        data_path=DATA_PATH,
        video_path=None,
        features=feature_spec(frames),
    )
    tables = {
        DATA_FILE: _to_table(frames),
        EPISODES_FILE: pa.Table.from_pandas(episodes, preserve_index=False),
        TASKS_FILE: pa.Table.from_pandas(tasks, preserve_index=True),
    }
    stats = json.dumps(frame_stats(frames), indent=1).encode()
    with atomic_directory(out_dir, overwrite=overwrite) as tmp:
        for part in (DATA_FILE, EPISODES_FILE, INFO_FILE):
            (tmp / part).parent.mkdir(parents=True, exist_ok=True)
        files = {
            str(part): write_hashed(tmp / part, lambda sink, table=table: pq.write_table(table, sink))
            for part, table in tables.items()
        }
        files[str(STATS_FILE)] = write_hashed(tmp / STATS_FILE, lambda sink: sink.write(stats))
        info[FILES_KEY] = files
        (tmp / INFO_FILE).write_text(json.dumps(info, indent=1, sort_keys=True))
