"""`pamae label`: the paper's rule-based coarse phase labels (Sec. III-C, docs/design.md §5).

    dg_t = g_t - g_{t-1},  v_t = ||p_t - p_{t-1}||
    t_c = min{t : dg_t < -delta_g}                       contact onset (gripper closes)
    t_m = min{t > t_c : v_t > delta_v and g_t < delta_c}  transport onset (moving, closed)
    y_t = 0 for t < t_c, 1 for t_c <= t < t_m, 2 for t >= t_m

Multi-grasp tasks (drawer, lid) restart the rule when the gripper re-opens (dg_t > delta_g)
*and another grasp follows*, so each grasp segment gets its own 0-1-2; after the last grasp
the paper's single-segment rule holds and the release and retreat stay in phase 2.

A label file records, in its Parquet key-value metadata, the store it was made from and that
store's `demos_fingerprint` (a hash of the labeler's inputs, shared by the store and its
rendered copy); `check_labels` refuses labels of another store, or written without it. It
also records the step that wrote it (`label`: what --overwrite may replace) and the sha256 of
its columns' values, verified by `read_label_table`, so a damaged file is refused.
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pamae.common.atomic import atomic_file, check_file_outputs, parquet_step
from pamae.common.settings import Setting, add_config_arguments, step_config
from pamae.common.table_digest import feed_columns, read_verified, write_table
from pamae.data.store import DATA_FILE, StoreError, read_info, read_parquet, read_store, verify_part
from pamae.data.store_write import add_store_step_arguments

PHASES = (0, 1, 2)
# the labeler's thresholds, for every step that labels phases (label, eval, video)
THRESHOLDS = {
    "--delta-g": Setting("phase_labels.delta_g", float, "gripper-closing threshold"),
    "--delta-v": Setting("phase_labels.delta_v", float, "eef speed threshold (m/step)"),
    "--delta-c": Setting("phase_labels.delta_c", float, "closed-gripper threshold on g_t"),
}
# the frame columns the labeler reads (with the store's task id, what demos_fingerprint hashes)
LABELED_COLUMNS = ("episode_index", "frame_index", "observation.gripper", "observation.eef_pos")
FINGERPRINT_KEY = b"pamae.demos_fingerprint"
DEMOS_KEY = b"pamae.demos"
STEP = "label"


def phase_labels(
    gripper: np.ndarray, eef_pos: np.ndarray, delta_g: float, delta_v: float, delta_c: float
) -> np.ndarray:
    """Coarse phase y_t in {0, 1, 2} for one episode's g_t (T,) and eef positions p_t (T, 3)."""
    g = np.asarray(gripper, dtype=np.float64)
    p = np.asarray(eef_pos, dtype=np.float64)
    if g.ndim != 1 or p.shape != (len(g), 3):
        raise ValueError(f"expected gripper (T,) and eef_pos (T, 3), got {g.shape} and {p.shape}")
    dg = np.diff(g, prepend=g[:1])
    v = np.linalg.norm(np.diff(p, axis=0, prepend=p[:1]), axis=1)
    closing = dg < -delta_g
    opening = dg > delta_g
    # closing_after[t]: does the gripper close again at some step > t?
    closing_after = np.zeros(len(g), dtype=bool)
    closing_after[:-1] = np.flip(np.logical_or.accumulate(np.flip(closing[1:])))
    labels = np.zeros(len(g), dtype=np.int8)
    phase = 0
    for t in range(len(g)):
        if phase == 0 and closing[t]:
            phase = 1
        elif phase == 1 and v[t] > delta_v and g[t] < delta_c:
            phase = 2
        elif phase > 0 and opening[t] and closing_after[t]:
            phase = 0
        labels[t] = phase
    return labels


def label_store(frames: pd.DataFrame, delta_g: float, delta_v: float, delta_c: float) -> pd.DataFrame:
    """Labels for every frame of a store, keyed by (episode_index, frame_index)."""
    parts = []
    for _, episode in frames.groupby("episode_index", sort=True):
        phase = phase_labels(
            episode["observation.gripper"].to_numpy(),
            np.stack(episode["observation.eef_pos"].to_numpy()),
            delta_g,
            delta_v,
            delta_c,
        )
        parts.append(
            pd.DataFrame(
                {
                    "episode_index": episode["episode_index"].to_numpy(np.int64),
                    "frame_index": episode["frame_index"].to_numpy(np.int64),
                    "phase": phase,
                    "expert_stage": episode["expert_stage"].to_numpy(np.int64),
                }
            )
        )
    return pd.concat(parts, ignore_index=True)


def expert_agreement(labels: pd.DataFrame, stage_phases: tuple[int, ...]) -> float:
    """Fraction of frames whose rule label equals the coarse phase of the expert's own stage."""
    if not stage_phases:
        return float("nan")
    expected = np.asarray(stage_phases)[labels["expert_stage"].to_numpy()]
    return float(np.mean(expected == labels["phase"].to_numpy()))


def demos_fingerprint(root: Path) -> str:
    """Hash of what a store's labels are computed from: its task id and its frames' episode and
    frame index, g_t and p_t, in file order. `pamae render` copies these unchanged, so a store
    and its rendered copy share it (their store_fingerprint differs: info.json changes)."""
    root = Path(root)
    info = read_info(root)
    verify_part(root, DATA_FILE, info)
    table = read_parquet(root / DATA_FILE, columns=list(LABELED_COLUMNS))
    digest = hashlib.sha256(str(info.get("task", "")).encode())
    feed_columns(digest, table, LABELED_COLUMNS)
    return digest.hexdigest()[:16]


def is_label_file(path: Path) -> bool:
    """A file `pamae label` wrote (what --overwrite may replace): its step recorded, or, from
    an older pamae, a store fingerprint."""
    if not Path(path).is_file():
        return False
    if parquet_step(path) == STEP:
        return True
    try:
        return FINGERPRINT_KEY in (pq.read_schema(path).metadata or {})
    except (OSError, pa.ArrowException):
        return False


def read_label_table(path: Path, columns: list[str] | None = None) -> pd.DataFrame:
    """A label file's table, refused (naming the file) when unreadable or when its values
    differ from the sha256 recorded when it was written."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"phase label file {path} is a directory; give the labels parquet file")
    return read_verified(path, columns, error=StoreError).to_pandas()


def write_labels(labels: pd.DataFrame, out: Path, demos: Path, overwrite: bool = False) -> None:
    """Write the label table of the store `demos` atomically (a temporary file renamed into
    place), with the store's path and demos_fingerprint in the file's key-value metadata."""
    table = pa.Table.from_pandas(labels, preserve_index=False)
    metadata = {
        **(table.schema.metadata or {}),
        FINGERPRINT_KEY: demos_fingerprint(demos).encode(),
        DEMOS_KEY: str(demos).encode(),
    }
    with atomic_file(out, overwrite=overwrite, looks_ours=is_label_file, what="a phase label file") as tmp:
        write_table(table.replace_schema_metadata(metadata), tmp, STEP)


def check_labels(path: Path, demos: Path) -> None:
    """Refuse the label file `path` for the store `demos` unless it was made from that store's
    demonstrations (equal demos_fingerprint); labels written without one are refused too."""
    path, demos = Path(path), Path(demos)
    if path.is_dir():
        raise ValueError(f"phase label file {path} is a directory; give the labels parquet file")
    try:
        metadata = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowException) as err:
        raise StoreError(f"{path} is not a readable Parquet file: {err}") from None
    if FINGERPRINT_KEY not in metadata:
        raise ValueError(
            f"{path} records no store fingerprint (written before labels carried one), so it cannot "
            f"be checked against the store {demos}; rerun `pamae label --demos <store> --out {path} "
            "--overwrite`"
        )
    made, expected = metadata[FINGERPRINT_KEY].decode(), demos_fingerprint(demos)
    if made != expected:
        source = metadata.get(DEMOS_KEY, b"?").decode()
        raise ValueError(
            f"{path} holds the labels of the store {source} (fingerprint {made}), not of the store "
            f"{demos} (fingerprint {expected}); give each store its own labels, in the same order, "
            "or rerun `pamae label` on it"
        )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, THRESHOLDS)
    add_store_step_arguments(parser, "labels parquet file to create")


def run(args: argparse.Namespace) -> None:
    from pamae.tasks import get_task

    _, thresholds = step_config(args, THRESHOLDS)
    check_file_outputs([args.out], args.overwrite, is_label_file, "a phase label file")
    store = read_store(args.demos)
    labels = label_store(store.frames, **thresholds)
    write_labels(labels, args.out, args.demos, overwrite=args.overwrite)
    agreement = expert_agreement(labels, get_task(store.info["task"]).expert_cls.stage_phases)
    shares = labels["phase"].value_counts(normalize=True).reindex(PHASES, fill_value=0.0)
    print(
        f"labeled {len(labels)} frames -> {args.out}; phase shares "
        + " / ".join(f"{share:.2f}" for share in shares)
        + f"; agreement with expert stages {agreement:.3f}"
    )
