"""`pamae env-state`: the privileged object state of every frame of a demo store, for diagnostics.

A diagnostic backbone (`pi0_privileged`, pamae.models.model_config.VARIANTS) sees the simulator's
object poses beside the images, to measure how much of a scale's failure is perception. The
state is re-read from each frame's stored sim state (as `pamae render` re-renders images), so
collection and the reported methods are untouched. Output: one parquet per store with
episode_index, frame_index, observation.environment_state (LeRobot's name for it) and
observation.grounding_target (`PamaeTask.grounding_target`: where the instruction's object is and
where it goes, the label of the grounding auxiliary objective, pi0_grounded) and
observation.pointing_target (`PamaeTask.pointing_targets`: the position of every thing the task's
instructions can name, zero-padded to POINTING_MAX x 3, their names in the file's metadata; the
labels of the pointing objective, pi0_pointing), stamped
with the store's demos fingerprint like a label file, so a rendered copy of the store reads it,
and with the sha256 of its values (pamae.common.table_digest), checked on read.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from pamae.common.atomic import atomic_file
from pamae.common.features import ENV_STATE_DIM, GROUNDING_DIM, POINTING_MAX
from pamae.common.settings import add_config_arguments, step_config
from pamae.common.table_digest import read_verified, write_table
from pamae.data.labels import DEMOS_KEY, FINGERPRINT_KEY, check_labels, demos_fingerprint
from pamae.data.store import read_store
from pamae.data.store_write import add_store_step_arguments

ENV_STATE_KEY = "observation.environment_state"
GROUNDING_KEY = "observation.grounding_target"
POINTING_KEY = "observation.pointing_target"
POINTING_NAMES_KEY = b"pamae.pointing_names"  # JSON list: the names of POINTING_KEY's positions, in order
STEP = "env-state"


def env_state_table(demos: Path, show_progress: bool = True) -> tuple[pd.DataFrame, list[str]]:
    """episode_index, frame_index, the (ENV_STATE_DIM,) object state, the (GROUNDING_DIM,)
    grounding target and the (POINTING_MAX * 3,) pointing targets of every frame, and the names of
    the pointing targets."""
    import robosuite

    from pamae.data.render import restore_episode

    store = read_store(demos)
    env_args = store.info["env_args"]
    env = robosuite.make(env_args["env_name"], **env_args["env_kwargs"], has_offscreen_renderer=False)
    frames = store.frames
    rows: list[np.ndarray] = []
    targets: list[np.ndarray] = []
    pointed: list[np.ndarray] = []
    with tqdm(
        total=len(frames), desc=f"env-state {Path(demos).name}", unit="frame", disable=not show_progress
    ) as bar:
        for _, episode in store.episodes.iterrows():
            restore_episode(env, episode)
            for state in frames["sim_state"].iloc[
                episode["dataset_from_index"] : episode["dataset_to_index"]
            ]:
                env.sim.set_state_from_flattened(np.asarray(state))
                env.sim.forward()
                rows.append(env.environment_state())
                targets.append(env.grounding_target())
                pointed.append(pointing_row(list(env.pointing_targets().values())))
            bar.update(episode["dataset_to_index"] - episode["dataset_from_index"])
    names = list(env.pointing_targets())  # the same names in every frame
    env.close()
    return pd.DataFrame(
        {
            "episode_index": frames["episode_index"].to_numpy(),
            "frame_index": frames["frame_index"].to_numpy(),
            ENV_STATE_KEY: list(np.stack(rows)),
            GROUNDING_KEY: list(np.stack(targets)),
            POINTING_KEY: list(np.stack(pointed)),
        }
    ), names


def pointing_row(positions: list[np.ndarray]) -> np.ndarray:
    """(POINTING_MAX * 3,) float32: the positions in order, zero-padded."""
    if len(positions) > POINTING_MAX:
        raise ValueError(f"{len(positions)} pointing targets exceed POINTING_MAX = {POINTING_MAX}")
    row = np.zeros((POINTING_MAX, 3), dtype=np.float32)
    if positions:
        row[: len(positions)] = np.stack(positions)
    return row.reshape(-1)


def write_env_state(
    table: pd.DataFrame, out: Path, demos: Path, overwrite: bool = False, pointing_names: list[str] = ()
) -> None:
    """Atomically, with the store's demos fingerprint (checked by `read_env_state`), the names of
    the pointing targets and the digest of its values (pamae.common.table_digest)."""
    arrow = pa.Table.from_pandas(table, preserve_index=False)
    metadata = {
        **(arrow.schema.metadata or {}),
        FINGERPRINT_KEY: demos_fingerprint(demos).encode(),
        DEMOS_KEY: str(demos).encode(),
        POINTING_NAMES_KEY: json.dumps(list(pointing_names)).encode(),
    }
    with atomic_file(Path(out), overwrite=overwrite) as tmp:
        write_table(arrow.replace_schema_metadata(metadata), tmp, STEP)


# each column's numbers per frame, with the name of the constant that sets it
WIDTHS = {
    ENV_STATE_KEY: (ENV_STATE_DIM, "ENV_STATE_DIM"),
    GROUNDING_KEY: (GROUNDING_DIM, "GROUNDING_DIM"),
    POINTING_KEY: (POINTING_MAX * 3, "POINTING_MAX x 3"),
}


@dataclass
class EnvStateFile:
    """An env-state file's columns aligned to a store's frames; the target columns are None in a
    file written before they existed."""

    env_state: np.ndarray  # (N, ENV_STATE_DIM)
    grounding: np.ndarray | None  # (N, GROUNDING_DIM)
    pointing: np.ndarray | None  # (N, POINTING_MAX, 3), zeros beyond the names
    pointing_names: list[str]

    def column(self, key: str, path: Path) -> np.ndarray:
        """A target column, refused by name where the file has none."""
        values = {GROUNDING_KEY: self.grounding, POINTING_KEY: self.pointing}[key]
        if values is None:
            raise ValueError(f"{path} has no column {key!r}: an older `pamae env-state` wrote it; rerun it")
        return values


def read_env_state_file(path: Path, frames: pd.DataFrame, demos: Path) -> EnvStateFile:
    """Every column of the file, read and verified once, aligned to `frames` of the store `demos`
    on (episode_index, frame_index); a file made from another store, or damaged, is refused."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"environment-state file {path} does not exist; run `pamae env-state`")
    check_labels(path, demos)  # the same provenance stamp as a label file
    schema = pq.read_schema(path)
    present = [key for key in WIDTHS if key in schema.names]
    if ENV_STATE_KEY not in present:
        raise ValueError(f"{path} has no column {ENV_STATE_KEY!r}; rerun `pamae env-state`")
    table = read_verified(path, ["episode_index", "frame_index", *present]).to_pandas()
    merged = frames[["episode_index", "frame_index"]].merge(
        table, on=["episode_index", "frame_index"], how="left"
    )
    values = {}
    for key in present:
        missing = merged[key].isna()
        if missing.any():
            raise ValueError(f"{path}: no {key} for {int(missing.sum())} frames of {demos}")
        values[key] = np.stack(merged[key].to_numpy()).astype(np.float32)
        width, width_name = WIDTHS[key]
        if values[key].shape[1] != width:
            raise ValueError(
                f"{path}: {values[key].shape[1]} numbers of {key} per frame, expected {width_name} = {width}"
            )
    pointing = values.get(POINTING_KEY)
    return EnvStateFile(
        values[ENV_STATE_KEY],
        values.get(GROUNDING_KEY),
        None if pointing is None else pointing.reshape(len(pointing), POINTING_MAX, 3),
        json.loads((schema.metadata or {}).get(POINTING_NAMES_KEY, b"[]")),
    )


def read_env_state(path: Path, frames: pd.DataFrame, demos: Path) -> np.ndarray:
    """(N, ENV_STATE_DIM) float32, aligned as `read_env_state_file`."""
    return read_env_state_file(path, frames, demos).env_state


def read_grounding_targets(path: Path, frames: pd.DataFrame, demos: Path) -> np.ndarray:
    """(N, GROUNDING_DIM) float32, aligned as `read_env_state_file`."""
    return read_env_state_file(path, frames, demos).column(GROUNDING_KEY, path)


def read_pointing(path: Path, frames: pd.DataFrame, demos: Path) -> tuple[list[str], np.ndarray]:
    """The names of the pointing targets and their positions (N, POINTING_MAX, 3), aligned as
    `read_env_state_file` (rows beyond the names are zeros)."""
    read = read_env_state_file(path, frames, demos)
    return read.pointing_names, read.column(POINTING_KEY, path)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)  # every step's convention; this one reads no setting
    add_store_step_arguments(parser, "environment-state parquet file to create")


def run(args: argparse.Namespace) -> None:
    step_config(args, {})  # validates the config
    if args.out.exists() and not args.overwrite:
        raise FileExistsError(f"{args.out} already exists; pass --overwrite to replace it")
    table, names = env_state_table(args.demos)
    write_env_state(table, args.out, args.demos, overwrite=args.overwrite, pointing_names=names)
    print(f"environment state of {len(table)} frames ({ENV_STATE_DIM} numbers each) -> {args.out}")
