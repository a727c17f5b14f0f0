"""`pamae env-state`: the privileged object state of every frame of a demo store, for diagnostics.

A diagnostic backbone (`pi0_privileged`, pamae.models.model_config.VARIANTS) sees the simulator's
object poses beside the images, to measure how much of a scale's failure is perception. The
state is re-read from each frame's stored sim state (as `pamae render` re-renders images), so
collection and the reported methods are untouched. Output: one parquet per store with
episode_index, frame_index and observation.environment_state (LeRobot's name for it), stamped
with the store's demos fingerprint like a label file, so a rendered copy of the store reads it,
and with the sha256 of its values (pamae.common.table_digest), checked on read.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
from tqdm import tqdm

from pamae.common.atomic import atomic_file
from pamae.common.features import ENV_STATE_DIM
from pamae.common.settings import add_config_arguments, step_config
from pamae.common.table_digest import read_verified, write_table
from pamae.data.labels import DEMOS_KEY, FINGERPRINT_KEY, check_labels, demos_fingerprint
from pamae.data.store import read_store
from pamae.data.store_write import add_store_step_arguments

ENV_STATE_KEY = "observation.environment_state"
STEP = "env-state"


def env_state_table(demos: Path, show_progress: bool = True) -> pd.DataFrame:
    """episode_index, frame_index and the (ENV_STATE_DIM,) object state of every frame."""
    import robosuite

    from pamae.data.render import restore_episode

    store = read_store(demos)
    env_args = store.info["env_args"]
    env = robosuite.make(env_args["env_name"], **env_args["env_kwargs"], has_offscreen_renderer=False)
    frames = store.frames
    rows: list[np.ndarray] = []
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
            bar.update(episode["dataset_to_index"] - episode["dataset_from_index"])
    env.close()
    return pd.DataFrame(
        {
            "episode_index": frames["episode_index"].to_numpy(),
            "frame_index": frames["frame_index"].to_numpy(),
            ENV_STATE_KEY: list(np.stack(rows)),
        }
    )


def write_env_state(table: pd.DataFrame, out: Path, demos: Path, overwrite: bool = False) -> None:
    """Atomically, with the store's demos fingerprint (checked by `read_env_state`) and the
    digest of its values (pamae.common.table_digest)."""
    arrow = pa.Table.from_pandas(table, preserve_index=False)
    metadata = {
        **(arrow.schema.metadata or {}),
        FINGERPRINT_KEY: demos_fingerprint(demos).encode(),
        DEMOS_KEY: str(demos).encode(),
    }
    with atomic_file(Path(out), overwrite=overwrite) as tmp:
        write_table(arrow.replace_schema_metadata(metadata), tmp, STEP)


def read_env_state(path: Path, frames: pd.DataFrame, demos: Path) -> np.ndarray:
    """(N, ENV_STATE_DIM) float32 aligned to `frames` of the store `demos` on (episode_index,
    frame_index); a file made from another store, or damaged, is refused."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"environment-state file {path} does not exist; run `pamae env-state`")
    check_labels(path, demos)  # the same provenance stamp as a label file
    table = read_verified(path, ["episode_index", "frame_index", ENV_STATE_KEY]).to_pandas()
    merged = frames[["episode_index", "frame_index"]].merge(
        table, on=["episode_index", "frame_index"], how="left"
    )
    missing = merged[ENV_STATE_KEY].isna()
    if missing.any():
        raise ValueError(f"{path}: no environment state for {int(missing.sum())} frames of {demos}")
    values = np.stack(merged[ENV_STATE_KEY].to_numpy()).astype(np.float32)
    if values.shape[1] != ENV_STATE_DIM:
        raise ValueError(
            f"{path}: {values.shape[1]} numbers per frame, expected ENV_STATE_DIM = {ENV_STATE_DIM}"
        )
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)  # every step's convention; this one reads no setting
    add_store_step_arguments(parser, "environment-state parquet file to create")


def run(args: argparse.Namespace) -> None:
    step_config(args, {})  # validates the config
    if args.out.exists() and not args.overwrite:
        raise FileExistsError(f"{args.out} already exists; pass --overwrite to replace it")
    table = env_state_table(args.demos)
    write_env_state(table, args.out, args.demos, overwrite=args.overwrite)
    print(f"environment state of {len(table)} frames ({ENV_STATE_DIM} numbers each) -> {args.out}")
