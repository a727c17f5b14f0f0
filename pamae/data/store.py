"""LeRobot-v3-style demonstration store, written with pyarrow (no lerobot dependency).

    DIR/meta/info.json           codebase_version, fps, features, totals, env_args, expert, versions
    DIR/meta/episodes.parquet    one row per episode: length, seed, success, instruction, model_file ...
    DIR/meta/stats.json          per-feature mean/std/min/max/q01/q99 over all frames
    DIR/data/chunk-000/file-000.parquet   one row per frame

Writes are atomic: everything goes to a sibling temporary directory that is renamed into
place only when complete, so a failed or killed job never leaves a half-written store.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

CODEBASE_VERSION = "v3.0"
DATA_FILE = Path("data/chunk-000/file-000.parquet")
INFO_FILE = Path("meta/info.json")
EPISODES_FILE = Path("meta/episodes.parquet")
STATS_FILE = Path("meta/stats.json")
IMAGE_KEYS = ("observation.images.agentview", "observation.images.wrist")
CAMERA_OF_KEY = {
    "observation.images.agentview": "agentview",
    "observation.images.wrist": "robot0_eye_in_hand",
}
VECTOR_KEYS = ("observation.state", "action", "observation.eef_pos", "sim_state")
STATS_KEYS = ("observation.state", "action", "observation.eef_pos", "observation.gripper")
REQUIRED_FRAME_COLUMNS = (
    "index",
    "episode_index",
    "frame_index",
    "timestamp",
    "task_index",
    "observation.state",
    "action",
    "sim_state",
    "observation.eef_pos",
    "observation.gripper",
    "expert_stage",
)
REQUIRED_EPISODE_COLUMNS = (
    "episode_index",
    "length",
    "seed",
    "success",
    "instruction",
    "task_index",
    "model_file",
    "ep_meta",
    "dataset_from_index",
    "dataset_to_index",
)


class StoreError(ValueError):
    """A store directory is missing, incomplete or inconsistent; the message names the file."""


@dataclass
class Store:
    """An opened store: info dict, episodes table, frames table (images as PNG bytes if rendered)."""

    root: Path
    info: dict
    episodes: pd.DataFrame
    frames: pd.DataFrame

    @property
    def has_images(self) -> bool:
        return all(key in self.frames.columns for key in IMAGE_KEYS)

    def episode_frames(self, episode_index: int) -> pd.DataFrame:
        return self.frames[self.frames["episode_index"] == episode_index]

    def vectors(self, key: str) -> np.ndarray:
        """A list-valued column as a 2-D array (frames x dim)."""
        return np.stack(self.frames[key].to_numpy())


def feature_spec(frames: pd.DataFrame) -> dict:
    """LeRobot-style `features` entry describing each frame column."""
    features = {}
    for column in frames.columns:
        value = frames[column].iloc[0]
        if isinstance(value, bytes | bytearray):
            features[column] = {"dtype": "image", "format": "png"}
        elif isinstance(value, list | np.ndarray):
            array = np.asarray(value)
            features[column] = {"dtype": str(array.dtype), "shape": list(array.shape)}
        else:
            features[column] = {"dtype": str(np.asarray(value).dtype), "shape": [1]}
    return features


def frame_stats(frames: pd.DataFrame) -> dict:
    """Per-dimension statistics that normalizers need (z-score and quantile)."""
    stats = {}
    for key in STATS_KEYS:
        if key not in frames.columns:
            continue
        values = np.asarray(
            np.stack(frames[key].to_numpy()) if key in VECTOR_KEYS else frames[key].to_numpy()
        )
        values = values.reshape(len(values), -1).astype(np.float64)
        stats[key] = {
            "mean": values.mean(0).tolist(),
            "std": values.std(0).tolist(),
            "min": values.min(0).tolist(),
            "max": values.max(0).tolist(),
            "q01": np.quantile(values, 0.01, axis=0).tolist(),
            "q99": np.quantile(values, 0.99, axis=0).tolist(),
            "count": [len(values)],
        }
    return stats


def _to_table(frame: pd.DataFrame) -> pa.Table:
    """pandas -> Arrow with list columns as float lists (not object blobs)."""
    arrays, names = [], []
    for column in frame.columns:
        values = frame[column].to_list()
        first = values[0] if values else None
        if isinstance(first, np.ndarray | list) and not isinstance(first, bytes | bytearray):
            dtype = np.asarray(first).dtype
            value_type = pa.float64() if dtype == np.float64 else pa.float32()
            arrays.append(pa.array([np.asarray(v).tolist() for v in values], type=pa.list_(value_type)))
        elif isinstance(first, bytes | bytearray):
            arrays.append(pa.array(values, type=pa.binary()))
        else:
            arrays.append(pa.array(frame[column].to_numpy()))
        names.append(column)
    return pa.Table.from_arrays(arrays, names=names)


@contextmanager
def atomic_directory(out_dir: Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary directory that replaces `out_dir` only if the block succeeds."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise FileExistsError(f"{out_dir} already exists; pass --overwrite to replace it")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        yield tmp
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


@contextmanager
def atomic_file(path: Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside `path` that replaces it only if the block succeeds."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass --overwrite to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(handle)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_store(
    out_dir: Path, info: dict, episodes: pd.DataFrame, frames: pd.DataFrame, overwrite: bool = False
) -> None:
    """Write a complete store atomically; `info` gets totals, features and codebase_version added."""
    missing = [c for c in REQUIRED_FRAME_COLUMNS if c not in frames.columns]
    if missing:
        raise StoreError(f"frames lack required columns {missing}")
    info = dict(info)
    info.update(
        codebase_version=CODEBASE_VERSION,
        total_episodes=int(len(episodes)),
        total_frames=int(len(frames)),
        data_path=str(DATA_FILE),
        features=feature_spec(frames),
    )
    with atomic_directory(out_dir, overwrite=overwrite) as tmp:
        (tmp / DATA_FILE).parent.mkdir(parents=True)
        (tmp / INFO_FILE).parent.mkdir(parents=True)
        pq.write_table(_to_table(frames), tmp / DATA_FILE)
        pq.write_table(pa.Table.from_pandas(episodes, preserve_index=False), tmp / EPISODES_FILE)
        (tmp / STATS_FILE).write_text(json.dumps(frame_stats(frames), indent=1))
        (tmp / INFO_FILE).write_text(json.dumps(info, indent=1, sort_keys=True))


def read_store(root: Path, columns: list[str] | None = None) -> Store:
    """Open a store, checking that every part exists and agrees with meta/info.json."""
    root = Path(root)
    if not root.is_dir():
        raise StoreError(f"store directory {root} does not exist")
    for part in (INFO_FILE, EPISODES_FILE, DATA_FILE):
        if not (root / part).is_file():
            raise StoreError(f"store {root} is incomplete: {part} is missing")
    try:
        info = json.loads((root / INFO_FILE).read_text())
    except json.JSONDecodeError as err:
        raise StoreError(f"{root / INFO_FILE} is not valid JSON: {err}") from None
    try:
        episodes = pq.read_table(root / EPISODES_FILE).to_pandas()
        frames = pq.read_table(root / DATA_FILE, columns=columns).to_pandas()
    except (pa.ArrowInvalid, OSError) as err:
        raise StoreError(f"store {root} has an unreadable Parquet file: {err}") from None
    missing = [c for c in REQUIRED_EPISODE_COLUMNS if c not in episodes.columns]
    if missing:
        raise StoreError(f"{root / EPISODES_FILE} lacks columns {missing}")
    if columns is None:
        missing = [c for c in REQUIRED_FRAME_COLUMNS if c not in frames.columns]
        if missing:
            raise StoreError(f"{root / DATA_FILE} lacks columns {missing}")
    if len(frames) != info.get("total_frames") or len(episodes) != info.get("total_episodes"):
        raise StoreError(
            f"store {root} is inconsistent: info.json says {info.get('total_episodes')} episodes / "
            f"{info.get('total_frames')} frames, files hold {len(episodes)} / {len(frames)}"
        )
    return Store(root=root, info=info, episodes=episodes, frames=frames)
