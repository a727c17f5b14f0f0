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

from pamae.common.atomic import atomic_file  # noqa: E402
from pamae.common.settings import add_config_arguments, step_config  # noqa: E402
from pamae.data.labels import check_labels, read_label_table  # noqa: E402
from pamae.data.render import restore_episode  # noqa: E402
from pamae.data.store import read_store  # noqa: E402
from pamae.tasks.sim import robosuite  # noqa: E402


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
    check_labels(labels_file, demos)
    labels = read_label_table(labels_file)
    phases = labels[labels["episode_index"] == episode_index]["phase"].to_numpy()
    episode = store.episodes.iloc[episode_index]
    states = store.episode_frames(episode_index)["sim_state"].to_numpy()
    env_args = store.info["env_args"]
    # drawn by the shared camera renderer: robosuite's own offscreen context would cost about a second
    env = robosuite.make(env_args["env_name"], **env_args["env_kwargs"], camera_size=size)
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


def draw_sheet(rows: list[tuple[str, list]], out: Path, gap: int = 6) -> None:
    """One strip per task: cells side by side (agentview over wrist), captions above each cell."""
    columns = max(len(cells) for _, cells in rows)
    cell_h, cell_w = rows[0][1][0][1].shape[:2]
    fig, axes = plt.subplots(len(rows), 1, figsize=(1.25 * columns, 2.9 * len(rows)), squeeze=False)
    for ax, (title, cells) in zip(axes[:, 0], rows, strict=True):
        strip = np.full((cell_h, columns * (cell_w + gap), 3), 255, dtype=np.uint8)
        for c, (caption, image) in enumerate(cells):
            x = c * (cell_w + gap)
            strip[:, x : x + cell_w] = image
            ax.text(x + cell_w / 2, -4, caption, ha="center", va="bottom", fontsize=6)
        ax.imshow(strip)
        ax.set_title(title, fontsize=8, loc="left", pad=14)
        ax.axis("off")
    fig.tight_layout()
    with atomic_file(out, overwrite=True) as tmp:
        fig.savefig(tmp, dpi=130, format="png")
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)  # reads no setting; a bad config or scale stops it all the same
    parser.add_argument("--demos", type=Path, nargs="+", required=True, help="one store per task")
    parser.add_argument("--labels", type=Path, nargs="+", required=True, help="labels, same order")
    parser.add_argument("--size", type=int, default=128, help="pixels per camera image")
    parser.add_argument("--out", type=Path, required=True, help="PNG file to write")


def run(args: argparse.Namespace) -> None:
    step_config(args)
    if len(args.demos) != len(args.labels):
        raise ValueError(f"got {len(args.demos)} --demos but {len(args.labels)} --labels")
    rows = [task_row(d, lab, args.size) for d, lab in zip(args.demos, args.labels, strict=True)]
    draw_sheet(rows, args.out)
    print(f"contact sheet of {len(rows)} tasks -> {args.out}")
