"""Torch datasets over demo stores (+ phase labels): single frames for pretraining, adjacent
frame pairs (t-1, t) of one episode for fine-tuning (L_smooth needs both frames).

All stores are concatenated into one frame table with global indices; images are decoded
from PNG once per store into one uint8 tensor (N, 2, S, S, 3), never per item; the fields
below are computed once for every frame into a table (N, ...). Items are dicts of tensors;
`__getitems__` gathers a whole batch of table rows (torch's DataLoader uses it when present),
which is what the training loop calls.

Per frame t (frame t holds the observation before action t):
    actions      a_t .. a_{t+H-1} (H, 7), the last action repeated past the episode end,
    action_mask  (H,) False on those repeated steps,
    phi          [g_t, g_t - g_{t-1}, ||a_{t-1}[:6]||, min(t / T95, 1)] (a_{-1} = 0, g_{-1} = g_0;
                 raw; why the arm-only norm: pamae/common/features.py; standardized in models/vla.py),
    phase        y_t from the label file (-1 when no labels were given; a label file made
                 from another store is refused: labels.check_labels),
    progress     t / (T - 1); first_index / future_index: global index of frame 0 and of
                 frame min(t + H, T - 1) of the same episode, future_progress the latter's
                 progress (ProgressVLA's targets).
"""

from __future__ import annotations

import hashlib
import io
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from PIL import Image
from torch.utils.data import Dataset

from pamae.common.features import POINTING_MAX, episode_phi, length_t95
from pamae.data.env_state import read_env_state_file
from pamae.data.labels import check_labels, read_label_table
from pamae.data.store import (
    DATA_FILE,
    EPISODES_FILE,
    FILES_KEY,
    IMAGE_KEYS,
    INFO_FILE,
    StoreError,
    image_bytes,
    part_digest,
    read_info,
    read_store,
    verify_part,
)
from pamae.data.tokenizer import WordTokenizer

FRAME_COLUMNS = [
    "episode_index",
    "frame_index",
    "task_index",
    "observation.state",
    "action",
    "observation.gripper",
]


def store_fingerprint(root: Path) -> str:
    """Content hash of a store (info.json, the episodes, and through info.json's recorded
    checksums the data file, images included), for context-cache keys and run settings; a
    store of an older pamae, without recorded checksums, gets its data file's own hash added."""
    digest = hashlib.sha256()
    for part in (INFO_FILE, EPISODES_FILE, DATA_FILE):
        if not (Path(root) / part).is_file():
            raise FileNotFoundError(f"store {root}: {part} is missing (not a demo store, or not there)")
    info = read_info(Path(root))
    verify_part(Path(root), EPISODES_FILE, info)
    for part in (INFO_FILE, EPISODES_FILE):
        digest.update((Path(root) / part).read_bytes())
    if FILES_KEY not in info:
        digest.update(part_digest(Path(root), DATA_FILE, info).encode())
    return digest.hexdigest()[:16]


def source_fingerprint(root: Path, env_state_file: Path | None = None) -> str:
    """What a store's context-cache file is keyed by: the store, and the environment-state file
    a privileged backbone also reads (its content hash)."""
    key = store_fingerprint(root)
    if env_state_file is None:
        return key
    return f"{key}-{hashlib.sha256(Path(env_state_file).read_bytes()).hexdigest()[:8]}"


def _png(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def decode_images(root: Path, out: np.ndarray, positions: np.ndarray, batch_rows: int = 1024) -> None:
    """Decode both cameras of every frame once, writing file row r to out[positions[r]]
    (out: uint8 (N, 2, S, S, 3)); batch by batch, so the PNG bytes never all sit in memory."""
    row = 0
    for batch in image_batches(root, batch_rows):
        columns = [image_bytes(batch.column(key)).to_pylist() for key in IMAGE_KEYS]
        for offset in range(batch.num_rows):
            frame = np.stack([_png(col[offset]) for col in columns])
            if frame.shape != tuple(out.shape[1:]):
                raise ValueError(
                    f"{root / DATA_FILE}: row {row + offset} has images {frame.shape}, expected "
                    f"{tuple(out.shape[1:])} (all stores must share one image size)"
                )
            out[positions[row + offset]] = frame  # numpy, not torch: no thread wake-ups per copy
        row += batch.num_rows
    if row != len(positions):
        raise ValueError(f"{root / DATA_FILE}: decoded {row} image rows, expected {len(positions)}")


def image_batches(root: Path, batch_rows: int) -> Iterator[pa.RecordBatch]:
    """The image columns of a store's data file, batch by batch: the file verified against its
    recorded checksum first (once per process), pyarrow's errors naming the file."""
    path = Path(root) / DATA_FILE
    verify_part(Path(root), DATA_FILE)
    try:
        yield from pq.ParquetFile(path).iter_batches(batch_size=batch_rows, columns=list(IMAGE_KEYS))
    except (pa.ArrowException, OSError) as err:
        raise StoreError(f"{path} is not a readable Parquet file: {err}") from None


def first_image_shape(root: Path) -> tuple[int, ...]:
    batch = next(image_batches(root, 1))
    return (len(IMAGE_KEYS), *_png(image_bytes(batch.column(IMAGE_KEYS[0]))[0].as_py()).shape)


def read_labels(path: Path, frames: pd.DataFrame, demos: Path) -> np.ndarray:
    """Phase y per frame, aligned to `frames` (of the store `demos`) on (episode_index,
    frame_index); labels made from another store's demonstrations are refused (check_labels)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"phase label file {path} is a directory; give the labels parquet file")
    if not path.is_file():
        raise FileNotFoundError(f"phase label file {path} does not exist")
    check_labels(path, demos)
    labels = read_label_table(path, columns=["episode_index", "frame_index", "phase"])
    merged = frames[["episode_index", "frame_index"]].merge(
        labels, on=["episode_index", "frame_index"], how="left"
    )
    missing = merged["phase"].isna()
    if missing.any():
        first = merged[missing].iloc[0]
        raise ValueError(
            f"{path}: no phase label for {int(missing.sum())} frames, "
            f"e.g. episode {int(first.episode_index)} frame {int(first.frame_index)}"
        )
    phase = merged["phase"].to_numpy(np.int64)
    if not np.isin(phase, (0, 1, 2)).all():
        raise ValueError(f"{path}: phase values must be 0, 1 or 2, found {sorted(set(phase.tolist()))}")
    return phase


@dataclass
class DemoSource:
    root: str
    fingerprint: str
    start: int  # global index of the store's first frame
    stop: int
    task: str = ""  # the store's task id (meta/info.json `task`)


class DemoData:
    """Every frame of the given stores in one table with global indices."""

    def __init__(
        self,
        demo_dirs: list[Path],
        label_files: list[Path] | None = None,
        load_images: bool = False,
        env_state_files: list[Path] | None = None,
    ):
        if not demo_dirs:
            raise ValueError("no demo stores given")
        for what, files in (("label", label_files), ("environment-state", env_state_files)):
            if files is not None and len(files) != len(demo_dirs):
                raise ValueError(
                    f"got {len(demo_dirs)} demo stores but {len(files)} {what} files; give one per store"
                )
        parts, episode_parts, phases, orders, env_states, targets, pointed = [], [], [], [], [], [], []
        self.pointing_names: list[list[str]] = []  # per store, the names of its pointing targets
        self.sources: list[DemoSource] = []
        self.instructions: list[str] = []
        start = 0
        for k, root in enumerate(demo_dirs):
            store = read_store(Path(root), columns=FRAME_COLUMNS)
            if len(store.frames) == 0:
                raise ValueError(f"store {root} has no frames")
            order = np.lexsort(
                (store.frames["frame_index"].to_numpy(), store.frames["episode_index"].to_numpy())
            )
            frames = store.frames.iloc[order].reset_index(drop=True)
            if load_images and not all(key in store.info.get("features", {}) for key in IMAGE_KEYS):
                raise ValueError(
                    f"store {root} has no rendered images ({', '.join(IMAGE_KEYS)}); run `pamae render`"
                )
            orders.append(order)
            episodes = store.episodes.set_index("episode_index")
            first_episode = len(self.instructions)
            local_ids = {e: first_episode + i for i, e in enumerate(sorted(frames["episode_index"].unique()))}
            self.instructions += [str(episodes.loc[e, "instruction"]) for e in sorted(local_ids)]
            frames["global_episode"] = frames["episode_index"].map(local_ids)
            parts.append(frames)
            phases.append(
                read_labels(label_files[k], frames, Path(root))
                if label_files is not None
                else np.full(len(frames), -1)
            )
            if env_state_files is not None:
                read = read_env_state_file(env_state_files[k], frames, Path(root))
                env_states.append(read.env_state)
                if read.grounding is not None:
                    targets.append(read.grounding)
                if read.pointing is not None:
                    self.pointing_names.append(read.pointing_names)
                    pointed.append(read.pointing)
            self.sources.append(
                DemoSource(
                    str(root),
                    source_fingerprint(Path(root), env_state_files[k] if env_state_files else None),
                    start,
                    start + len(frames),
                    str(store.info.get("task", "")),
                )
            )
            start += len(frames)
            episode_parts.append(frames.groupby("global_episode", sort=True).size().to_numpy())
        frames = pd.concat(parts, ignore_index=True)
        self.num_frames = len(frames)
        self.state = torch.from_numpy(np.stack(frames["observation.state"].to_numpy()).astype(np.float32))
        self.action = torch.from_numpy(np.stack(frames["action"].to_numpy()).astype(np.float32))
        self.gripper = torch.from_numpy(frames["observation.gripper"].to_numpy(np.float32).copy())
        self.episode = torch.from_numpy(frames["global_episode"].to_numpy(np.int64).copy())
        self.frame = torch.from_numpy(frames["frame_index"].to_numpy(np.int64).copy())
        # which store each frame comes from (one store = one task; a frame's task_index is only
        # the row of its instruction in that store's meta/tasks.parquet)
        self.task = torch.repeat_interleave(
            torch.arange(len(self.sources)), torch.tensor([s.stop - s.start for s in self.sources])
        )
        self.phase = torch.from_numpy(np.concatenate(phases).astype(np.int64))
        self.lengths = torch.from_numpy(np.concatenate(episode_parts).astype(np.int64))
        self.episode_start = torch.cumsum(self.lengths, 0) - self.lengths
        if not torch.equal(self.frame, torch.arange(self.num_frames) - self.episode_start[self.episode]):
            raise ValueError(
                f"frame_index must run 0..T-1 within every episode of {', '.join(map(str, demo_dirs))}"
            )
        self.images = self._decode(demo_dirs, orders) if load_images else None
        # the privileged object state (diagnostic variants only), raw
        self.env_state = torch.from_numpy(np.concatenate(env_states)) if env_states else None
        # the grounding auxiliary objective's labels (pi0_grounded), where every file has them
        self.grounding = (
            torch.from_numpy(np.concatenate(targets)) if targets and len(targets) == len(env_states) else None
        )
        # and the pointing objective's (pi0_pointing): every named thing's position
        self.pointing = (
            torch.from_numpy(np.concatenate(pointed)) if pointed and len(pointed) == len(env_states) else None
        )

    def _decode(self, demo_dirs: list[Path], orders: list[np.ndarray]) -> torch.Tensor:
        """All images in one preallocated tensor, in global frame order (no concatenation copy)."""
        images = np.empty((self.num_frames, *first_image_shape(demo_dirs[0])), dtype=np.uint8)
        for root, order, source in zip(demo_dirs, orders, self.sources, strict=True):
            positions = np.empty(len(order), dtype=np.int64)
            positions[order] = np.arange(len(order)) + source.start  # file row order[j] -> global j
            decode_images(Path(root), images, positions)
        return torch.from_numpy(images)

    @property
    def has_labels(self) -> bool:
        return bool((self.phase >= 0).all())

    def t95(self, episodes: torch.Tensor | None = None) -> float:
        """T95 of the episode lengths (of the episodes where the bool mask `episodes` is True)."""
        lengths = self.lengths if episodes is None else self.lengths[episodes]
        return length_t95(lengths.numpy())

    def holdout(self, per_store: int) -> torch.Tensor:
        """Bool mask over episodes: True for the last `per_store` episodes (by episode_index) of
        every store, the held-out validation episodes that training never sees."""
        held = torch.zeros(len(self.lengths), dtype=torch.bool)
        if per_store <= 0:
            return held
        for source in self.sources:
            episodes = torch.unique(self.episode[source.start : source.stop])
            if len(episodes) <= per_store:
                raise ValueError(
                    f"store {source.root} has {len(episodes)} episodes: too few to hold out {per_store} "
                    "for validation and still train (scales.<S>.train.validation_episodes)"
                )
            held[episodes[-per_store:]] = True
        return held

    def task_of(self, index: torch.Tensor) -> list[str]:
        """Task id of each global frame index (from its store)."""
        starts = torch.tensor([source.start for source in self.sources])
        which = torch.searchsorted(starts, index, right=True) - 1
        return [self.sources[k].task for k in which.tolist()]

    def frames_of(self, episodes: torch.Tensor) -> torch.Tensor:
        """Global indices of the frames of the episodes where the bool mask is True."""
        return torch.nonzero(episodes[self.episode], as_tuple=True)[0]

    def phi(self, t95: float) -> torch.Tensor:
        """phi_t for every frame, episode by episode."""
        parts = []
        for e, start in enumerate(self.episode_start.tolist()):
            stop = start + int(self.lengths[e])
            parts.append(episode_phi(self.gripper[start:stop].numpy(), self.action[start:stop].numpy(), t95))
        return torch.from_numpy(np.concatenate(parts))

    def tokens(self, tokenizer: WordTokenizer, max_tokens: int) -> torch.Tensor:
        """Instruction ids per episode (E, max_tokens)."""
        return torch.stack([tokenizer.encode(text, max_tokens) for text in self.instructions])

    def pointing_tokens(self, tokenizer: WordTokenizer, max_tokens: int) -> torch.Tensor:
        """Ids of each store's pointing-target names (S, POINTING_MAX, max_tokens), 0 where a
        store names fewer things."""
        out = torch.zeros((len(self.pointing_names), POINTING_MAX, max_tokens), dtype=torch.long)
        for s, names in enumerate(self.pointing_names):
            for j, name in enumerate(names):
                out[s, j] = tokenizer.encode(name, max_tokens)
        return out


class FrameDataset(Dataset):
    """One item per frame (pretraining); `episodes` (bool per episode) limits the items to
    those episodes' frames (the training split), while `frames` still serves any frame."""

    def __init__(
        self,
        data: DemoData,
        tokenizer: WordTokenizer,
        horizon: int,
        max_tokens: int,
        t95: float,
        episodes: torch.Tensor | None = None,
    ):
        self.data = data
        self.horizon = horizon
        self.episode_tokens = data.tokens(tokenizer, max_tokens)
        self.pointing_tokens = (
            data.pointing_tokens(tokenizer, max_tokens) if data.pointing is not None else None
        )
        self.phi = data.phi(t95)
        self.episode_stop = data.episode_start + data.lengths
        self.episodes = torch.ones(len(data.lengths), dtype=torch.bool) if episodes is None else episodes
        self.items = data.frames_of(self.episodes)
        self.table = self._frame_table()

    def _frame_table(self) -> dict[str, torch.Tensor]:
        """Every item field of every frame (N, ...), computed once, so that a batch is one row
        gather per field (`index_select`) instead of about twenty small tensor ops."""
        d = self.data
        index = torch.arange(d.num_frames)
        episode = d.episode
        start, stop = d.episode_start[episode], self.episode_stop[episode]
        steps = index[:, None] + torch.arange(self.horizon)[None, :]
        mask = steps < stop[:, None]
        steps = torch.minimum(steps, stop[:, None] - 1)
        future = torch.minimum(index + self.horizon, stop - 1)
        return {
            "state": d.state,
            "actions": d.action[steps],
            "action_mask": mask,
            "phi": self.phi,
            "phase": d.phase,
            "tokens": self.episode_tokens[episode],
            "progress": (index - start).float() / (stop - start - 1).clamp_min(1).float(),
            "first_index": start,
            "future_index": future,
            "future_progress": (future - start).float() / (stop - start - 1).clamp_min(1).float(),
            **({"env_state": d.env_state} if d.env_state is not None else {}),
            **({"grounding": d.grounding} if d.grounding is not None else {}),
            **(
                {"pointing": d.pointing, "pointing_tokens": self.pointing_tokens[d.task]}
                if d.pointing is not None
                else {}
            ),
        }

    def __len__(self) -> int:
        return len(self.items)

    def frames(self, index: torch.Tensor, images: bool = True) -> dict[str, torch.Tensor]:
        """A batch of frames by global index (B,): rows of the frame table (and the images)."""
        batch = {"index": index, **{key: column.index_select(0, index) for key, column in self.table.items()}}
        if images and self.data.images is not None:
            # whole-row copies: images[index] goes element by element, 10x slower here
            batch["images"] = self.data.images.index_select(0, index)
        return batch

    def __getitems__(self, ids: list[int]) -> dict[str, torch.Tensor]:
        return self.frames(self.items[torch.as_tensor(ids, dtype=torch.long)])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.__getitems__([i]).items()}


class PairDataset(FrameDataset):
    """One item per adjacent pair (t-1, t) of one episode (fine-tuning): keys 'prev', 'cur'."""

    def __init__(self, *args, **kwargs):  # FrameDataset's arguments
        super().__init__(*args, **kwargs)
        self.current = self.items[self.data.frame[self.items] >= 1]

    def __len__(self) -> int:
        return len(self.current)

    def __getitems__(self, ids: list[int]) -> dict[str, dict[str, torch.Tensor]]:
        cur = self.current[torch.as_tensor(ids, dtype=torch.long)]
        return {"prev": self.frames(cur - 1), "cur": self.frames(cur)}

    def __getitem__(self, i: int) -> dict[str, dict[str, torch.Tensor]]:
        items = self.__getitems__([i])
        return {key: {k: v[0] for k, v in part.items()} for key, part in items.items()}
