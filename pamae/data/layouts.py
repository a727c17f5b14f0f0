"""`pamae layouts`: a task's first frames on many episode seeds, with where the named things are.

A layout is what a policy sees before the arm moves (both cameras, the instruction, the robot
state) and the grounding target of that scene (`PamaeTask.grounding_target`: where the
instruction's object is and where it goes). It costs one reset and one render, no scripted
demonstration (about 150 a second here), so a backbone can be taught to find the named object on
thousands of scenes while it learns to act from a few dozen demos: `pamae train --layouts FILE`
co-trains a grounded backbone's head on them, in either stage (a study: docs/protocol.md, "Teaching
the binding on rendered layouts"). The file is one compressed .npz (`LAYOUT_ARRAYS`, plus the task
and the randomization), written atomically.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from pamae.common.atomic import atomic_file
from pamae.common.features import GROUNDING_DIM, STATE_DIM
from pamae.common.settings import Setting, add_config_arguments, lookup, step_config
from pamae.common.step_reads import SPLIT_BLOCKS
from pamae.data.tokenizer import WordTokenizer, words

# array -> (what it holds, its shape after the layout axis; "S" is the image size)
LAYOUT_ARRAYS = {
    "seeds": ("the episode seed of each layout", ()),
    "instructions": ("the instruction", ()),
    "agentview": ("the agentview camera's first frame, uint8", ("S", "S", 3)),
    "wrist": ("the wrist camera's first frame, uint8", ("S", "S", 3)),
    "state": ("the robot state s_0", (STATE_DIM,)),
    "grounding": ("PamaeTask.grounding_target(), metres", (GROUNDING_DIM,)),
}


def make_layouts(task: str, count: int, seed: int, image_size: int, randomization: float) -> dict:
    """The first frames of episodes seed .. seed + count - 1 of `task`, as LAYOUT_ARRAYS."""
    from pamae.tasks.registry import make_env

    env = make_env(task, camera_size=image_size, randomization=randomization, observations=False)
    rows: dict[str, list] = {key: [] for key in LAYOUT_ARRAYS}
    try:
        for episode in tqdm(range(seed, seed + count), desc=f"layouts {task}", mininterval=5.0):
            env.reset_episode(episode)
            views = env.render_cameras()
            rows["seeds"].append(episode)
            rows["instructions"].append(env.instruction)
            rows["agentview"].append(views["agentview"])
            rows["wrist"].append(views["robot0_eye_in_hand"])
            rows["state"].append(env.robot_state())
            rows["grounding"].append(env.grounding_target())
    finally:
        env.close()
    return {key: np.stack(values) for key, values in rows.items()}


def write_layouts(path: Path, arrays: dict, task: str, randomization: float, overwrite: bool = False) -> None:
    """LAYOUT_ARRAYS plus where they come from (`task`, `randomization`), atomically."""
    with atomic_file(Path(path), overwrite=overwrite) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, task=np.array(task), randomization=np.array(randomization), **arrays)


@dataclass
class Layouts:
    """Layouts files read for training: images (N, 2, S, S, 3) uint8 in the store's camera order,
    token ids (N, max_tokens), state (N, STATE_DIM), grounding targets (N, GROUNDING_DIM); `tasks`:
    the task of each file, in order."""

    tasks: tuple[str, ...]
    images: torch.Tensor
    tokens: torch.Tensor
    state: torch.Tensor
    grounding: torch.Tensor

    def __len__(self) -> int:
        return len(self.tokens)

    def batch(self, rows: torch.Tensor) -> dict[str, torch.Tensor]:
        return {
            "images": self.images[rows],
            "tokens": self.tokens[rows],
            "state": self.state[rows],
            "grounding": self.grounding[rows],
        }


def read_layouts(path: Path, tokenizer: WordTokenizer, max_tokens: int, image_size: int) -> Layouts:
    """A file of `pamae layouts`, checked against what the run trains on: every array present with
    its shape, the stores' image size, and no instruction word the stores' vocabulary lacks (it
    would read as <unk>); errors name the file and the array."""
    path = Path(path)
    arrays = _load_arrays(path)
    count = len(arrays["seeds"])
    for key, (what, tail) in LAYOUT_ARRAYS.items():
        shape = (count, *(image_size if d == "S" else d for d in tail))
        if arrays[key].shape != shape:
            raise ValueError(f"{path}: {key!r} ({what}) has shape {arrays[key].shape}, expected {shape}")
    unknown = sorted({w for text in arrays["instructions"] for w in words(str(text))} - set(tokenizer.vocab))
    if unknown:
        raise ValueError(
            f"{path}: its instructions use words the stores' instructions never do ({unknown}): "
            "make the layouts from the task the stores are of"
        )
    return Layouts(
        (str(arrays.get("task", "")),),
        torch.from_numpy(np.stack([arrays["agentview"], arrays["wrist"]], axis=1)),
        torch.stack([tokenizer.encode(str(text), max_tokens) for text in arrays["instructions"]]),
        torch.from_numpy(arrays["state"].astype(np.float32)),
        torch.from_numpy(arrays["grounding"].astype(np.float32)),
    )


LAYOUT_TENSORS = ("images", "tokens", "state", "grounding")  # Layouts' per-layout tensors


def _load_arrays(path: Path) -> dict[str, np.ndarray]:
    """Every array of a layouts file (LAYOUT_ARRAYS, and "task" where written); the error names
    the file and the first array it lacks."""
    if not path.is_file():
        raise FileNotFoundError(f"layouts file {path} does not exist; run `pamae layouts`")
    with np.load(path, allow_pickle=False) as data:
        arrays = {key: data[key] for key in (*LAYOUT_ARRAYS, "task") if key in data}
    missing = [key for key in LAYOUT_ARRAYS if key not in arrays]
    if missing:
        raise ValueError(
            f"{path}: no array {missing[0]!r} ({LAYOUT_ARRAYS[missing[0]][0]}); rerun `pamae layouts`"
        )
    return arrays


def layouts_instructions(paths: list[Path] | None) -> list[str]:
    """The instructions of layouts files (none for None), for a pretraining vocabulary: the
    layouts are training data, and a few demos need not use every word a task's instructions can."""
    return [str(text) for path in paths or [] for text in _load_arrays(Path(path))["instructions"]]


def read_layouts_files(
    paths: list[Path], tokenizer: WordTokenizer, max_tokens: int, image_size: int
) -> Layouts:
    """Several files of `pamae layouts` (one per task, as `pamae train --layouts` takes them), each
    checked by `read_layouts`, as one set."""
    parts = [read_layouts(path, tokenizer, max_tokens, image_size) for path in paths]
    if not parts:
        raise ValueError("no layouts files given")
    return Layouts(
        tuple(task for part in parts for task in part.tasks),
        *(torch.cat([getattr(part, key) for part in parts]) for key in LAYOUT_TENSORS),
    )


IMAGE_SIZE = Setting("scale.data.image_size", int, "camera image side in pixels")


def split_settings(block: str) -> dict[str, Setting]:
    """The layouts settings of the demo split whose config block is `block`: how many and from which
    episode seed (`<block>.layouts`), and that split's --randomization, as `pamae collect` reads it.
    pamae.data.collect is imported here, not at the top: it pulls in robosuite, which the training
    runs that read layouts files (`read_layouts`) need not load."""
    from pamae.data.collect import split_settings as demo_settings

    return {
        "--count": Setting(f"{block}.layouts.count", int, "how many layouts (episode seeds)"),
        "--seed": Setting(f"{block}.layouts.seed_start", int, "the first episode seed"),
        "--randomization": demo_settings(block)["--randomization"],
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, split_settings("scale.data<.pretrain>"))
    parser.add_argument(
        "--split",
        choices=tuple(SPLIT_BLOCKS),
        default="demos",
        help="whose scenes: the layouts block and randomization of the config's demo split (default demos)",
    )
    parser.add_argument("--task", required=True, help="a task id (pamae.tasks)")
    parser.add_argument("--out", type=Path, required=True, help=".npz file to create")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")


def run(args: argparse.Namespace) -> None:
    config, split = step_config(args, split_settings(SPLIT_BLOCKS[args.split]))
    if split["count"] < 1:
        raise ValueError(f"--count must be positive, got {split['count']}")
    if args.out.exists() and not args.overwrite:
        raise FileExistsError(f"{args.out} already exists; pass --overwrite to replace it")
    size, randomization = lookup(config, IMAGE_SIZE, args.config), split["randomization"]
    arrays = make_layouts(args.task, split["count"], split["seed"], size, randomization)
    write_layouts(args.out, arrays, args.task, randomization, overwrite=args.overwrite)
    print(f"{split['count']} layouts of {args.task} ({size} px, randomization {randomization}) -> {args.out}")
