"""Demonstration store in the LeRobotDataset v3.0 layout, written with pyarrow (no lerobot
dependency); lerobot's own `LeRobotDataset(repo_id, root=DIR)` loads it offline.

    DIR/meta/info.json           codebase_version, fps, features (dtype/shape/names), totals,
                                 chunk/file sizes, data_path template, splits, robot_type;
                                 ours: task (the store's task id), env_args, expert, versions
    DIR/meta/tasks.parquet       index = task string (the instruction), column task_index = row
    DIR/meta/episodes/chunk-000/file-000.parquet
                                 one row per episode: lerobot's columns (episode_index, tasks,
                                 length, data/..., meta/episodes/..., dataset_from/to_index) and
                                 ours (seed, success, instruction, model_file, ep_meta ...)
    DIR/meta/stats.json          per-feature mean/std/min/max/q01/q99/count
    DIR/data/chunk-000/file-000.parquet   one row per frame; images as struct {bytes, path}

A frame's task_index is the row of its instruction in tasks.parquet (so 0 in a one-instruction
store), never a cross-task id: the store's task id is info["task"]. We always write one data
file and one episodes file. `read_store` hands images back as PNG bytes.

Writes are atomic: everything goes to a sibling temporary directory that is renamed into
place only when complete, so a failed or killed job never leaves a half-written store.
`read_store` refuses non-finite states, actions or gripper openings and actions outside the
controller's range [-1, 1] (a flipped byte in a Parquet page reads back as, say, 827.3).

info.json's `pamae_files` records the sha256 and size of every other file of the store,
hashed as it is written; a reader verifies each file it reads against it, once per file per
process (`verify_part`), and refuses a damaged one, naming the file and what did not match
(a store of an older pamae, without `pamae_files`, is read unverified). The store's
fingerprint (a hash of info.json and the episodes) thereby covers the data file's content.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
from PIL import Image

from pamae.common.table_digest import read_table

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"  # lerobot's template
DATA_FILE = Path(DATA_PATH.format(chunk_index=0, file_index=0))
INFO_FILE = Path("meta/info.json")
TASKS_FILE = Path("meta/tasks.parquet")
EPISODES_FILE = Path("meta/episodes/chunk-000/file-000.parquet")
LEGACY_EPISODES_FILE = Path("meta/episodes.parquet")  # stores of the older episodes layout
STATS_FILE = Path("meta/stats.json")
FILES_KEY = "pamae_files"  # info.json: {path in the store: {"sha256": hex, "bytes": size}}
DIGEST = "sha256"
# lerobot's defaults (limits for appending; we always write a single file of each kind)
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
IMAGE_KEYS = ("observation.images.agentview", "observation.images.wrist")
IMAGE_NAMES = ["height", "width", "channel"]
IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])  # HF datasets' Image()
ACTION_LIMIT = 1.0 + 1e-6  # |a| bound of every stored action (OSC deltas and gripper are in [-1, 1])
# DART stores only: the perturbed action the env executed (`action` is the expert's label)
EXECUTED_ACTION_KEY = "action.executed"
ACTION_KEYS = ("action", EXECUTED_ACTION_KEY)  # bounded by ACTION_LIMIT
FINITE_KEYS = ("observation.state", *ACTION_KEYS, "observation.gripper")  # checked by read_store
IMAGE_STATS_SAMPLES = 100  # frames decoded for the image statistics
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
# lerobot v3's own episode columns, filled in by write_store
LEROBOT_EPISODE_COLUMNS = (
    "tasks",
    "data/chunk_index",
    "data/file_index",
    "meta/episodes/chunk_index",
    "meta/episodes/file_index",
)
INFO_KEYS = (
    "codebase_version",
    "robot_type",
    "total_episodes",
    "total_frames",
    "total_tasks",
    "chunks_size",
    "data_files_size_in_mb",
    "video_files_size_in_mb",
    "fps",
    "splits",
    "data_path",
    "video_path",
    "features",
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


def _is_image(value) -> bool:
    return isinstance(value, bytes | bytearray)


def _decode(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def image_bytes(column: pa.Array | pa.ChunkedArray) -> pa.Array | pa.ChunkedArray:
    """The PNG bytes of a stored image column (struct {bytes, path}) as a binary column."""
    if isinstance(column, pa.ChunkedArray):
        return pa.chunked_array([image_bytes(chunk) for chunk in column.chunks], type=pa.binary())
    return column.field("bytes") if pa.types.is_struct(column.type) else column


def is_store(path: Path) -> bool:
    """A directory that a pamae step wrote as a demo store (its meta/info.json says so)."""
    try:
        return "codebase_version" in json.loads((Path(path) / INFO_FILE).read_text())
    except (OSError, ValueError):
        return False


def file_record(path: Path) -> dict:
    """{sha256, bytes} of a file as it is on disk."""
    with Path(path).open("rb") as file:
        digest = hashlib.file_digest(file, DIGEST)
    return {DIGEST: digest.hexdigest(), "bytes": Path(path).stat().st_size}


def _flat_values(column: pa.ChunkedArray) -> tuple[np.ndarray, np.ndarray | None]:
    """A numeric column's values as one flat array, and for a vector column the table row of
    each value (None for a scalar column: value i is row i)."""
    array = column.combine_chunks()
    if pa.types.is_list(array.type) or pa.types.is_fixed_size_list(array.type):
        return array.flatten().to_numpy(zero_copy_only=False), pc.list_parent_indices(array).to_numpy()
    return array.to_numpy(zero_copy_only=False), None


def check_frame_values(table: pa.Table, path: Path) -> None:
    """Refuse a frame table (read from `path`) whose state, action or gripper holds a NaN or
    inf, or whose action leaves [-ACTION_LIMIT, ACTION_LIMIT]; the error names the row, its
    episode and frame, and the value. Vectorized: milliseconds for a million values."""
    for key in FINITE_KEYS:
        if key not in table.column_names:
            continue
        values, rows = _flat_values(table.column(key))
        bad = ~np.isfinite(values)
        if key in ACTION_KEYS:
            bad |= np.abs(values) > ACTION_LIMIT
        if not bad.any():
            continue
        i = int(np.argmax(bad))
        row = i if rows is None else int(rows[i])
        name = key if rows is None else f"{key}[{i - int(np.searchsorted(rows, row))}]"
        where = f"row {row}"
        if "episode_index" in table.column_names and "frame_index" in table.column_names:
            episode = table.column("episode_index")[row].as_py()
            frame = table.column("frame_index")[row].as_py()
            where += f" (episode {episode}, frame {frame})"
        what = "outside [-1, 1]" if np.isfinite(values[i]) else "not finite"
        raise StoreError(
            f"{path}: {where} has {name} = {values[i]:.6g}, {what} ({int(bad.sum())} such values in "
            f"{key}); the store is corrupt or was not written by `pamae collect`: collect it again"
        )


def read_info(root: Path) -> dict:
    """meta/info.json of the store at `root`, checked to be of the layout this reader knows."""
    root = Path(root)
    try:
        info = json.loads((root / INFO_FILE).read_text())
    except json.JSONDecodeError as err:
        raise StoreError(f"{root / INFO_FILE} is not valid JSON: {err}") from None
    version = info.get("codebase_version")
    if version != CODEBASE_VERSION:
        raise StoreError(
            f"{root / INFO_FILE} has codebase_version {version!r}; this reader needs {CODEBASE_VERSION!r}"
        )
    return info


# files verified by this process: (path, size, mtime, inode, recorded digest)
_verified: set[tuple] = set()
# files hashed by this process: (path, size, mtime, inode) -> {sha256, bytes}
_hashed: dict[tuple, dict] = {}


def current_record(path: Path) -> dict:
    """file_record of `path`, hashed once per process (again only if the file changes)."""
    status = os.stat(path)
    key = (str(Path(path).resolve()), status.st_size, status.st_mtime_ns, status.st_ino)
    if key not in _hashed:
        _hashed[key] = file_record(path)
    return _hashed[key]


def part_digest(root: Path, part: Path, info: dict | None = None) -> str:
    """The sha256 of a store's file: the verified one info.json records, or for a store of an
    older pamae (no pamae_files) the file's own."""
    info = read_info(root) if info is None else info
    if FILES_KEY in info:
        verify_part(root, part, info)
        return info[FILES_KEY][str(part)][DIGEST]
    return current_record(Path(root) / part)[DIGEST]


def verify_part(root: Path, part: Path, info: dict | None = None) -> None:
    """Refuse the file `part` of the store `root` if its size or sha256 differs from what
    info.json's pamae_files recorded when the store was written; each file is hashed once per
    process (again only if it changes on disk). Stores without pamae_files are not verified."""
    root = Path(root)
    info = read_info(root) if info is None else info
    record = info.get(FILES_KEY, {}).get(str(part))
    path = root / part
    if record is None:
        if FILES_KEY in info:
            raise StoreError(f"{root / INFO_FILE} records no checksum of {part}: the store is not intact")
        return
    try:
        status = os.stat(path)
    except FileNotFoundError:
        raise StoreError(f"store {root} is incomplete: {part} is missing") from None
    key = (str(path.resolve()), status.st_size, status.st_mtime_ns, status.st_ino, record[DIGEST])
    if key in _verified:
        return
    if status.st_size != record["bytes"]:
        raise StoreError(
            f"{path} is damaged: it holds {status.st_size} bytes, {root / INFO_FILE} recorded "
            f"{record['bytes']} when the store was written; write the store again"
        )
    found = current_record(path)[DIGEST]
    if found != record[DIGEST]:
        raise StoreError(
            f"{path} is damaged: its {DIGEST} is {found[:16]}..., {root / INFO_FILE} recorded "
            f"{record[DIGEST][:16]}... when the store was written; write the store again"
        )
    _verified.add(key)


def read_parquet(path: Path, columns: list[str] | None = None) -> pa.Table:
    """A store part's table, errors naming the file (its digest is info.json's: verify_part)."""
    return read_table(path, columns, error=StoreError)


def read_store(root: Path, columns: list[str] | None = None) -> Store:
    """Open a store, checking that every part exists and agrees with meta/info.json."""
    root = Path(root)
    if not root.is_dir():
        raise StoreError(f"store directory {root} does not exist")
    for part in (INFO_FILE, TASKS_FILE, EPISODES_FILE, DATA_FILE):
        if not (root / part).is_file():
            hint = ""
            if (root / LEGACY_EPISODES_FILE).is_file():
                hint = f" ({LEGACY_EPISODES_FILE} marks a store of the older layout: collect it again)"
            raise StoreError(f"store {root} is incomplete: {part} is missing{hint}")
    info = read_info(root)
    for part in (EPISODES_FILE, TASKS_FILE, DATA_FILE):
        verify_part(root, part, info)
    episodes = read_parquet(root / EPISODES_FILE).to_pandas()
    tasks = read_parquet(root / TASKS_FILE).to_pandas()
    table = read_parquet(root / DATA_FILE, columns=columns)
    check_frame_values(table, root / DATA_FILE)
    for key in IMAGE_KEYS:
        if key in table.column_names:
            table = table.set_column(table.column_names.index(key), key, image_bytes(table.column(key)))
    frames = table.to_pandas()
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
    if "task_index" not in tasks.columns or not np.array_equal(tasks["task_index"], np.arange(len(tasks))):
        raise StoreError(f"{root / TASKS_FILE} must hold a task_index column equal to its row numbers")
    if not episodes["task_index"].between(0, len(tasks) - 1).all():
        raise StoreError(
            f"{root / EPISODES_FILE} has a task_index outside the {len(tasks)} rows of {TASKS_FILE}"
        )
    return Store(root=root, info=info, episodes=episodes, frames=frames)
