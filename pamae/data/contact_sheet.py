"""`pamae contact-sheet`: one row per task showing what the task is, from a collected demo.

Columns are chosen by a rule, not by hand: the first frame, every frame where the phase label
changes, and the last frame (success). Each cell stacks the agentview image over the wrist
image, re-rendered from the stored sim state at --size px.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from pamae.data.render import restore_episode  # noqa: E402
from pamae.data.store import atomic_file, read_store  # noqa: E402
from pamae.sim import robosuite  # noqa: E402


def key_frames(phases: np.ndarray) -> list[tuple[int, str]]:
    """(frame, caption) for the start, each phase change and the final (success) frame."""
    chosen = [(0, "start")]
    for t in np.flatnonzero(np.diff(phases) != 0) + 1:
        chosen.append((int(t), f"phase {phases[t]} (t={t})"))
    chosen.append((len(phases) - 1, f"success (t={len(phases) - 1})"))
    return chosen


def task_row(demos: Path, labels_file: Path, size: int, episode_index: int = 0) -> tuple[str, list]:
    """Rendered (caption, image) cells for one task's demo episode."""
    import pamae.tasks  # noqa: F401 - registers the envs

    store = read_store(demos)
    labels = pq.read_table(labels_file).to_pandas()
    phases = labels[labels["episode_index"] == episode_index]["phase"].to_numpy()
    episode = store.episodes.iloc[episode_index]
    states = store.episode_frames(episode_index)["sim_state"].to_numpy()
    env_args = store.info["env_args"]
    env = robosuite.make(
        env_args["env_name"], **env_args["env_kwargs"], has_offscreen_renderer=True, camera_size=size
    )
    restore_episode(env, episode)
    cells = []
    for t, caption in key_frames(phases):
        env.sim.set_state_from_flattened(np.asarray(states[t]))
        env.sim.forward()
        views = env.render_cameras()
        cells.append((caption, np.concatenate([views["agentview"], views["robot0_eye_in_hand"]], axis=0)))
    env.close()
    title = f'{store.info["task"]}: "{episode["instruction"]}"'
    return title, cells


def draw_sheet(rows: list[tuple[str, list]], out: Path) -> None:
    columns = max(len(cells) for _, cells in rows)
    fig, axes = plt.subplots(len(rows), columns, figsize=(1.6 * columns, 3.4 * len(rows)), squeeze=False)
    for r, (title, cells) in enumerate(rows):
        for c in range(columns):
            ax = axes[r][c]
            ax.axis("off")
            if c < len(cells):
                ax.imshow(cells[c][1])
                # the row title rides on the first cell's first line; others leave that line empty
                heading = title if c == 0 else ""
                ax.set_title(f"{heading}\n{cells[c][0]}", fontsize=7, loc="left")
    fig.tight_layout()
    with atomic_file(out, overwrite=True) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--demos", type=Path, nargs="+", required=True, help="one store per task")
    parser.add_argument("--labels", type=Path, nargs="+", required=True, help="labels, same order")
    parser.add_argument("--size", type=int, default=128, help="pixels per camera image")
    parser.add_argument("--out", type=Path, required=True, help="PNG file to write")


def run(args: argparse.Namespace) -> None:
    if len(args.demos) != len(args.labels):
        raise ValueError(f"got {len(args.demos)} --demos but {len(args.labels)} --labels")
    rows = [task_row(d, lab, args.size) for d, lab in zip(args.demos, args.labels, strict=True)]
    draw_sheet(rows, args.out)
    print(f"contact sheet of {len(rows)} tasks -> {args.out}")
