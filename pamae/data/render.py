"""`pamae render`: re-create every frame's camera images from its stored sim state.

robomimic's states-to-obs idea: collection stores MuJoCo states, this step turns them into
PNG images of any size, so images can be re-rendered at another size without re-collecting.
Each episode is rebuilt from its own MJCF (`model_file`) and `ep_meta`, which also restores
fixture placements that the flattened state does not hold.
"""

from __future__ import annotations

import argparse
import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
from PIL import Image
from tqdm import tqdm

import pamae.tasks  # noqa: F401 - registers the task envs with robosuite
from pamae.common.atomic import check_replaceable
from pamae.common.heap import frozen_heap
from pamae.common.settings import Setting, add_config_arguments, step_config
from pamae.data.store import CAMERA_OF_KEY, IMAGE_KEYS, Store, is_store, read_store
from pamae.data.store_write import add_store_step_arguments, write_store
from pamae.tasks.base import PamaeTask
from pamae.tasks.rollout import restore_scene
from pamae.tasks.sim import robosuite


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an RGB uint8 image (fast compression: rendering dominates anyway)."""
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def decode_png(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def restore_episode(env: PamaeTask, episode: pd.Series) -> None:
    """Load an episode's scene exactly as collected (model file + episode meta)."""
    restore_scene(env, json.loads(episode["ep_meta"]), episode["model_file"])


def render_frames(env: PamaeTask, sim_states: list[np.ndarray]) -> dict[str, list[bytes]]:
    """PNG bytes per image key for each sim state, in order."""
    images: dict[str, list[bytes]] = {key: [] for key in IMAGE_KEYS}
    for state in sim_states:
        env.sim.set_state_from_flattened(np.asarray(state))
        env.sim.forward()
        views = env.render_cameras()
        for key in IMAGE_KEYS:
            images[key].append(encode_png(views[CAMERA_OF_KEY[key]]))
    return images


def render_store(
    demos: Path, out: Path, size: int, overwrite: bool = False, show_progress: bool = True
) -> Store:
    """Write a copy of the store at `demos` with both camera images at `size` x `size`."""
    if size < 16:
        raise ValueError(f"--size must be at least 16 pixels, got {size}")
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists; pass --overwrite to replace it")
    if overwrite:
        check_replaceable(out, is_store, "a demo store")
    store = read_store(demos)
    env_args = store.info["env_args"]
    frames = store.frames.copy()
    columns: dict[str, list[bytes]] = {key: [] for key in IMAGE_KEYS}
    total = len(frames)
    # no offscreen renderer of robosuite's (it would build a render context per restored episode):
    # `render_cameras` draws through the process's shared one; the heap stays out of the full
    # collection that robosuite runs for every sim a restore frees
    with frozen_heap():
        env = robosuite.make(env_args["env_name"], **env_args["env_kwargs"], camera_size=size)
        bar = tqdm(total=total, desc=f"render {demos.name}", unit="frame", disable=not show_progress)
        try:
            for _, episode in store.episodes.iterrows():
                restore_episode(env, episode)
                episode_frames = frames.iloc[episode["dataset_from_index"] : episode["dataset_to_index"]]
                rendered = render_frames(env, episode_frames["sim_state"].to_list())
                for key in IMAGE_KEYS:
                    columns[key].extend(rendered[key])
                bar.update(len(episode_frames))
        finally:
            bar.close()
            env.close()
    for key in IMAGE_KEYS:
        frames[key] = columns[key]
    info = dict(store.info)
    info["image_size"] = size
    write_store(out, info, store.episodes, frames, overwrite=overwrite)
    return read_store(out)


SETTINGS = {"--size": Setting("scale.data.image_size", int, "image height = width in pixels")}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, SETTINGS)
    add_store_step_arguments(parser, "rendered store directory to create")


def run(args: argparse.Namespace) -> None:
    _, settings = step_config(args, SETTINGS)
    store = render_store(args.demos, args.out, settings["size"], args.overwrite)
    print(f"rendered {len(store.frames)} frames x 2 cameras at {settings['size']} px -> {args.out}")
