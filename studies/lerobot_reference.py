"""An external reference (issue 28, build item 5; docs/references.md): a standard LeRobot policy,
ACT, trained from scratch by LeRobot's own `lerobot-train` on our demo stores and evaluated by
our engine on exactly `pamae eval`'s trial states, into `pamae eval`'s episode table.

Runs in the lerobot scratch venv that scripts/check_lerobot.sh builds (LEROBOT_VENV, default
/tmp/pamae-lerobot-venv). `train` needs nothing of ours; `eval` imports this checkout's `pamae`
(put first on sys.path) and takes what only the project venv has (robosuite, mujoco ...) from
that venv's site-packages, appended after the scratch venv's own (PAMAE_VENV, default
<repo>/.venv), so lerobot keeps its own torch, numpy and datasets.

    VENV=/tmp/pamae-lerobot-venv
    $VENV/bin/python studies/lerobot_reference.py train --stores results/cpu/rendered/drawer_cycle \\
        --out /tmp/act/drawer_cycle --steps 3000 [--batch-size 16 --seed 0 ...]
    $VENV/bin/python studies/lerobot_reference.py eval --policy /tmp/act/drawer_cycle \\
        --task drawer_cycle --seed 0 --config config.yaml --scale cpu --out act_drawer_cycle.parquet

`train` writes --out/train (lerobot-train's output_dir: checkpoints/<step>/pretrained_model),
--out/train.log (lerobot-train's log), --out/command.json (the exact argv) and
--out/summary.json (the log's step times, wall and CPU seconds of the whole run). `eval` reads
the trial settings (trials, E, time limit, batch, eval_seed_start, randomization) from the
config's scale as `pamae eval` does, each flag of pamae.evaluation.eval.SETTINGS overriding one.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import site
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
METHOD = "act_lerobot"
STEP = "lerobot_reference"  # recorded in the table's Parquet metadata: what --overwrite may replace

# Our stores' lerobot keys (pamae.data.store.IMAGE_KEYS, checked by tests/test_lerobot_reference.py)
# and the keys of the engine's observation (pamae.evaluation.engine.observe) that hold the same image.
IMAGE_KEYS = ("observation.images.agentview", "observation.images.wrist")
OBS_KEY_OF = {key: key.removeprefix("observation.images.") for key in IMAGE_KEYS}
STATE_KEY = "observation.state"
TASK_KEY = "task"  # where LeRobotDataset puts an episode's instruction (ACT itself reads none)

# The small ACT of this study: every setting lerobot-train is given besides the flags below
# (docs/references.md says why each). Same ResNet-18 and transformer as lerobot's default ACT,
# narrower (256 wide, 2 encoder layers), chunk = our horizon H = 16.
ACT_SETTINGS: dict[str, Any] = {
    "policy.type": "act",
    "policy.device": "cpu",
    "policy.use_amp": False,
    "policy.push_to_hub": False,
    "policy.vision_backbone": "resnet18",
    "policy.pretrained_backbone_weights": None,  # from scratch, as our methods' encoders
    "policy.replace_final_stride_with_dilation": 0,  # an int field in ACTConfig
    "policy.n_obs_steps": 1,
    "policy.chunk_size": 16,
    "policy.n_action_steps": 8,  # only lerobot's select_action uses it; our engine executes E
    "policy.temporal_ensemble_coeff": None,
    "policy.pre_norm": False,
    "policy.feedforward_activation": "relu",
    "policy.dim_model": 256,
    "policy.n_heads": 8,
    "policy.dim_feedforward": 1024,
    "policy.n_encoder_layers": 2,
    "policy.n_decoder_layers": 1,
    "policy.use_vae": True,
    "policy.latent_dim": 32,
    "policy.n_vae_encoder_layers": 2,
    "policy.kl_weight": 10.0,
    "policy.dropout": 0.1,
    "policy.optimizer_lr": 1e-4,
    "policy.optimizer_lr_backbone": 1e-4,
    "policy.optimizer_weight_decay": 1e-4,
    "dataset.use_imagenet_stats": True,
    "dataset.image_transforms.enable": False,
    "eval_freq": 0,
    "wandb.enable": False,
}


def flag_value(value: Any) -> str:
    """A value as draccus parses it on lerobot-train's command line."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


def train_argv(args: argparse.Namespace, repo_id: str, root: Path) -> list[str]:
    """lerobot-train's command line for `args` (ACT_SETTINGS, then the flags of `train`)."""
    settings = {
        **ACT_SETTINGS,
        "policy.chunk_size": args.chunk_size,
        "policy.n_action_steps": min(args.execute, args.chunk_size),
        "policy.dim_model": args.dim_model,
        "policy.dim_feedforward": 4 * args.dim_model,
        "policy.n_encoder_layers": args.encoder_layers,
        "policy.optimizer_lr": args.lr,
        "policy.optimizer_lr_backbone": args.lr,
        "dataset.repo_id": repo_id,
        "dataset.root": root,
        "batch_size": args.batch_size,
        "steps": args.steps,
        "seed": args.seed,
        "num_workers": args.num_workers,
        "log_freq": args.log_freq,
        "save_freq": args.save_freq or args.steps,
        "output_dir": args.out / "train",
    }
    lerobot_train = Path(sys.executable).parent / "lerobot-train"
    return [str(lerobot_train), *(f"--{key}={flag_value(value)}" for key, value in settings.items())]


LOG_LINE = re.compile(r"step:(\S+) .*?loss:(\S+) .*?updt_s:(\S+) data_s:(\S+)")


def unit(text: str) -> float:
    """lerobot's formatted numbers: '1K' -> 1000, '0.123' -> 0.123."""
    scale = {"K": 1e3, "M": 1e6, "B": 1e9}.get(text[-1:], 1.0)
    return float(text[:-1] if scale != 1.0 else text) * scale


def step_times(log: str) -> list[dict]:
    """The training lines of a lerobot-train log: step, loss and the mean seconds per update
    (`updt_s`: forward, backward, optimizer) and per batch load (`data_s`) since the last line."""
    return [
        {"step": int(unit(step)), "loss": float(loss), "update_s": float(update), "data_s": float(data)}
        for step, loss, update, data in LOG_LINE.findall(log)
    ]


def train(args: argparse.Namespace) -> None:
    if len(args.stores) > 1:
        raise SystemExit(
            "lerobot-train (0.4.4) trains on one dataset: give one store per run (docs/references.md)"
        )
    store = args.stores[0].resolve()
    if not (store / "meta" / "info.json").is_file():
        raise SystemExit(f"{store} is not a demo store (no meta/info.json)")
    if (args.out / "train").exists():
        raise SystemExit(f"{args.out / 'train'} exists; lerobot-train needs a new output_dir")
    args.out.mkdir(parents=True, exist_ok=True)
    argv = train_argv(args, f"local/{store.name}", store)
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "HF_DATASETS_OFFLINE": "1",
        "HF_HOME": str(args.out / "hf"),  # datasets' cache, never beside the store
        "OMP_NUM_THREADS": str(args.threads),
        "MKL_NUM_THREADS": str(args.threads),
    }
    (args.out / "command.json").write_text(json.dumps({"argv": argv, "threads": args.threads}, indent=1))
    log = args.out / "train.log"
    start = time.monotonic()
    with log.open("w") as out:
        done = subprocess.run(argv, stdout=out, stderr=subprocess.STDOUT, env=env, check=False)
    wall = time.monotonic() - start
    child = resource.getrusage(resource.RUSAGE_CHILDREN)  # lerobot-train's CPU time, start-up included
    lines = step_times(log.read_text())
    if done.returncode != 0:
        print(log.read_text()[-4000:], file=sys.stderr)
        raise SystemExit(f"lerobot-train failed (exit {done.returncode}); log {log}")
    update = [line["update_s"] for line in lines]
    summary = {
        "out": str(args.out),
        "steps": args.steps,
        "batch_size": args.batch_size,
        "log_lines": lines,
        "update_s_median": float(np.median(update)) if update else None,
        "wall_s": round(wall, 1),
        "cpu_s": round(child.ru_utime + child.ru_stime, 1),
        "checkpoint": str(checkpoint_dir(args.out)),
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary))


def checkpoint_dir(path: Path) -> Path:
    """A lerobot `pretrained_model` directory: `path` itself, or the last checkpoint of a
    `train` --out directory."""
    for candidate in (path, path / "pretrained_model", path / "train/checkpoints/last/pretrained_model"):
        if (candidate / "config.json").is_file() and (candidate / "model.safetensors").is_file():
            return candidate
    raise FileNotFoundError(f"{path}: no lerobot pretrained_model (config.json, model.safetensors) there")


def lerobot_batch(observations: Sequence[dict], image_keys: Sequence[str]) -> dict:
    """The engine's observations as one batch in LeRobot's keys, each camera as LeRobotDataset
    gives a frame of our stores (its PNG decoded to float32 (3, H, W) in [0, 1], i.e. uint8 / 255),
    the 11-D robot state as stored, and the instructions under `task`."""
    batch: dict[str, Any] = {}
    for key in image_keys:
        if key not in OBS_KEY_OF:
            raise ValueError(f"the policy reads camera {key!r}; our stores have {', '.join(IMAGE_KEYS)}")
        images = np.stack([np.asarray(obs[OBS_KEY_OF[key]]) for obs in observations])
        if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
            name = OBS_KEY_OF[key]
            raise ValueError(f"obs[{name!r}] must be uint8 (H, W, 3), got {images.dtype} {images.shape[1:]}")
        batch[key] = torch.from_numpy(images).permute(0, 3, 1, 2).float().div(255.0).contiguous()
    states = [np.asarray(obs["state"], dtype=np.float32) for obs in observations]
    batch[STATE_KEY] = torch.from_numpy(np.stack(states))
    batch[TASK_KEY] = [str(obs["instruction"]) for obs in observations]
    return batch


class LeRobotChunkPolicy:
    """What our engine asks of a policy (pamae.evaluation.engine.ChunkPolicy) over a LeRobot
    policy and its pre/post-processors: observations in (lerobot_batch), the whole predicted
    chunk out, unnormalized and clipped to [-1, 1] as pamae.models.policy.Policy returns it; the
    engine executes the first E and re-plans. `predict_action_chunk` is lerobot's one-call chunk
    (no action queue, no temporal ensembling). ACT at inference draws nothing (its latent is 0),
    so an episode has no memory."""

    needs_images = True
    needs_env_state = False
    MIN_BATCH = 8  # padded as pamae.models.policy.Policy pads: a trial's actions do not depend on its batch

    def __init__(self, policy: Any, preprocessor: Any, postprocessor: Any):
        config = policy.config
        if getattr(config, "temporal_ensemble_coeff", None) is not None:
            raise ValueError("the policy ensembles chunks over time: set temporal_ensemble_coeff None")
        self.policy, self.preprocessor, self.postprocessor = policy, preprocessor, postprocessor
        self.image_keys = list(config.image_features)
        if not self.image_keys:
            raise ValueError("the policy reads no camera; our engine renders both for it")
        shapes = {key: tuple(config.image_features[key].shape) for key in self.image_keys}
        if len(set(shapes.values())) != 1 or any(s[0] != 3 or s[1] != s[2] for s in shapes.values()):
            raise ValueError(f"expected square RGB cameras of one size, got {shapes}")
        self.image_size = int(shapes[self.image_keys[0]][1])
        self.horizon = int(config.chunk_size)

    def new_episode(self, seed: int) -> None:
        return None

    def predict_chunks(
        self, observations: list[dict], histories: list[dict], episodes: list[Any]
    ) -> list[tuple[np.ndarray, dict | None]]:
        count = len(observations)
        if not count == len(histories) == len(episodes) > 0:
            raise ValueError(
                f"predict_chunks needs as many observations, histories and episodes (at least one), "
                f"got {count}, {len(histories)} and {len(episodes)}"
            )
        rows = list(range(count)) + [count - 1] * max(0, self.MIN_BATCH - count)
        batch = lerobot_batch([observations[i] for i in rows], self.image_keys)
        with torch.inference_mode():
            chunk = self.postprocessor(self.policy.predict_action_chunk(self.preprocessor(batch)))
        actions = torch.as_tensor(chunk)[:count].float().clamp(-1.0, 1.0).cpu().numpy()
        if actions.shape[1:] != (self.horizon, 7):
            raise ValueError(f"expected action chunks ({self.horizon}, 7), got {actions.shape[1:]}")
        return [(actions[i], None) for i in range(count)]


def add_project_packages(venv: Path) -> None:
    """Make this checkout's `pamae` and the project venv's packages importable here: the
    checkout first, the project venv's site-packages last (after lerobot's)."""
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    packages = venv / "lib" / version / "site-packages"
    if not packages.is_dir():
        raise SystemExit(f"PAMAE_VENV={venv}: no {packages}; run `make setup` in the checkout")
    site.addsitedir(str(packages))
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))


def load_act(path: Path) -> LeRobotChunkPolicy:
    """A trained lerobot ACT checkpoint and its saved pre/post-processors (normalization
    statistics of the training store), on the CPU, through lerobot's own API."""
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    model = checkpoint_dir(path)
    policy = ACTPolicy.from_pretrained(str(model))
    policy.to("cpu").eval()
    preprocessor, postprocessor = make_pre_post_processors(
        policy.config,
        pretrained_path=str(model),
        preprocessor_overrides={"device_processor": {"device": "cpu"}},
    )
    return LeRobotChunkPolicy(policy, preprocessor, postprocessor)


def evaluate(args: argparse.Namespace) -> None:
    from pamae.common.atomic import atomic_files, check_file_outputs, written_by
    from pamae.common.settings import check_trial_seeds, output_file, step_config
    from pamae.common.table_digest import write_table
    from pamae.evaluation.eval import SETTINGS, evaluate_trials, labelled_tables

    torch.set_num_threads(args.threads)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a local checkpoint: nothing to download
    config, settings = step_config(args, SETTINGS)
    check_trial_seeds(config, args.seed, settings["trials"], settings["eval_seed_start"])
    output_file(args.out, "--out")
    check_file_outputs([args.out], args.overwrite, written_by(STEP), "an evaluation table")
    policy = load_act(args.policy)
    episodes, chunks = evaluate_trials(policy, args.task, args.seed, settings)
    episodes, _ = labelled_tables(episodes, chunks, args.method)
    with atomic_files([args.out], args.overwrite, written_by(STEP), "an evaluation table") as (tmp,):
        write_table(episodes, tmp, STEP)
    success = float(episodes["success"].mean())
    print(json.dumps({"task": args.task, "seed": args.seed, "method": args.method, "success_rate": success}))


def add_eval_arguments(parser: argparse.ArgumentParser) -> None:
    """`pamae eval`'s trial settings (--config/--scale and SETTINGS' flags) and this study's own."""
    from pamae.common.settings import add_config_arguments, non_negative_int
    from pamae.evaluation.eval import SETTINGS

    add_config_arguments(parser, SETTINGS)
    parser.add_argument("--policy", type=Path, required=True, help="train's --out, or a pretrained_model dir")
    parser.add_argument("--task", required=True, help="task id")
    parser.add_argument("--seed", type=non_negative_int, required=True, help="training seed (trial states)")
    parser.add_argument("--method", default=METHOD, help=f"method name in the table (default {METHOD})")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1, as pamae eval)")
    parser.add_argument("--out", type=Path, required=True, help="episodes parquet to write")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    fit = commands.add_parser("train", help="lerobot-train's ACT on one store")
    fit.add_argument("--stores", type=Path, nargs="+", required=True, help="rendered demo store(s)")
    fit.add_argument("--out", type=Path, required=True, help="new directory for the run")
    fit.add_argument("--steps", type=int, default=3000)
    fit.add_argument("--batch-size", type=int, default=16)
    fit.add_argument("--seed", type=int, default=0)
    fit.add_argument("--chunk-size", type=int, default=ACT_SETTINGS["policy.chunk_size"])
    fit.add_argument("--execute", type=int, default=8, help="E: policy.n_action_steps (select_action only)")
    fit.add_argument("--dim-model", type=int, default=ACT_SETTINGS["policy.dim_model"])
    fit.add_argument("--encoder-layers", type=int, default=ACT_SETTINGS["policy.n_encoder_layers"])
    fit.add_argument("--lr", type=float, default=ACT_SETTINGS["policy.optimizer_lr"])
    fit.add_argument("--num-workers", type=int, default=0, help="data loader workers (default 0)")
    fit.add_argument(
        "--threads", type=int, default=1, help="torch CPU threads (default 1: faster beside other jobs)"
    )
    fit.add_argument("--log-freq", type=int, default=100)
    fit.add_argument("--save-freq", type=int, default=0, help="0: at the end only")
    run = commands.add_parser("eval", help="our engine on pamae eval's trial states (eval --help: its flags)")
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["eval"]:  # its flags are pamae eval's: pamae must import first
        add_project_packages(Path(os.environ.get("PAMAE_VENV", REPO / ".venv")))
        add_eval_arguments(run)
    args = parser.parse_args(argv)
    if args.command == "train":
        train(args)
    else:
        evaluate(args)


if __name__ == "__main__":
    main()
