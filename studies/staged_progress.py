"""Closed-loop success and staged progress of checkpoints on `pamae eval`'s own trial states,
and the paired comparison of two such evaluations (the single-task competence study of
docs/protocol.md).

    python studies/staged_progress.py eval CKPT --task drawer_cycle --trials 20 [--execute 8]
        [--flow-steps N] [--zero-noise] >> results.jsonl
    python studies/staged_progress.py snapshot RUN/last.pt --out SNAPSHOTS
    python studies/staged_progress.py watch WORK_DIR --steps 1500 3000 --out SNAPSHOTS
    python studies/staged_progress.py compare results.jsonl A B

`eval` prints one JSON line: success count and each trial's progress (the furthest point on the
task's sub-goal chain, `pamae eval`'s `progress` column). `snapshot` turns an intermediate
last.pt into evaluable checkpoints, raw_STEP.pt and (when the run keeps one) ema_STEP.pt, for a
success-against-training curve from one run; `watch` snapshots a running job's last.pt (the
workflow's --work-dir) as each of --steps is checkpointed, and returns once all are taken.
`compare` pairs two lines (selected by their `name`) trial by trial: b, c and the exact
McNemar p of success, and the mean progress difference with a sign-flip p
(100k flips of a generator seeded 0).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from pamae.common.heap import frozen_heap
from pamae.evaluation.engine import make_eval_envs, run_episodes
from pamae.evaluation.references import time_limit, trial_env_seeds
from pamae.models.checkpoint import DIGESTS_KEY, CheckpointError, load_checkpoint, save_checkpoint
from pamae.models.policy import load_policy
from pamae.reporting.metrics import mcnemar_exact


def evaluate(args: argparse.Namespace) -> dict:
    torch.set_num_threads(1)
    policy = load_policy(args.checkpoint)
    if args.flow_steps:
        policy.flow_steps = args.flow_steps
    if args.zero_noise:  # the flow starts at z = 0: every draw of the sampler becomes zeros
        torch.randn = lambda shape, generator=None, **kwargs: torch.zeros(shape, **kwargs)
    seeds = trial_env_seeds(args.seed, args.trials, args.eval_seed_start)
    with frozen_heap():
        envs = make_eval_envs(args.task, 10, policy, args.randomization)
        logs = run_episodes(envs, policy, seeds, args.execute, time_limit(args.task, None))
    return {
        "name": args.name or str(args.checkpoint),
        "task": args.task,
        "execute": args.execute,
        "flow_steps": policy.flow_steps,
        "zero_noise": args.zero_noise,
        "success": sum(log.success for log in logs),
        "progress": [round(log.progress, 4) for log in logs],
    }


def snapshot(args: argparse.Namespace) -> list[Path]:
    data = load_checkpoint(args.last)
    step = int(data["step"])
    kept = {k: v for k, v in data.items() if k not in ("optimizer", "ema", "format", DIGESTS_KEY)}
    kept["total_steps"] = step  # evaluable: a finished run of `step` steps
    args.out.mkdir(parents=True, exist_ok=True)
    written = [args.out / f"raw_{step}.pt"]
    save_checkpoint(written[0], kept)
    if data.get("ema") is not None:
        prefix = "module."
        weights = {k[len(prefix) :]: v for k, v in data["ema"].items() if k.startswith(prefix)}
        written.append(args.out / f"ema_{step}.pt")
        save_checkpoint(written[1], {**kept, "model": weights})
    return written


def watch(args: argparse.Namespace) -> list[Path]:
    """Poll WORK_DIR/last.pt (rewritten every checkpoint_every steps) and snapshot it at --steps."""
    wanted, written, seen = set(args.steps), [], None
    last = args.work_dir / "last.pt"
    while wanted:
        if last.exists() and (stamp := last.stat().st_mtime_ns) != seen:
            seen = stamp
            try:
                step = int(load_checkpoint(last)["step"])
            except (CheckpointError, KeyError):
                continue  # replaced while read: the next poll reads the new one
            if step in wanted:
                args.last = last
                written += snapshot(args)
                wanted.discard(step)
                print(f"step {step}: {written[-1]}", flush=True)
            elif wanted and step > max(wanted):
                raise SystemExit(f"{last} is at step {step}, past {sorted(wanted)}: missed")
        time.sleep(args.poll)
    return written


def compare(args: argparse.Namespace) -> str:
    rows = {row["name"]: row for row in map(json.loads, args.results.read_text().splitlines())}
    missing = [name for name in (args.a, args.b) if name not in rows]
    if missing:
        raise SystemExit(f"{args.results}: no line named {', '.join(missing)}; it has {', '.join(rows)}")
    a, b = (np.array(rows[name]["progress"]) for name in (args.a, args.b))
    won, lost = int(((a >= 1) & (b < 1)).sum()), int(((a < 1) & (b >= 1)).sum())
    difference = a - b
    signs = np.random.default_rng(0).choice([-1.0, 1.0], size=(100_000, len(difference)))
    flipped = np.abs((signs * difference).mean(axis=1))
    p_progress = float((flipped >= abs(difference.mean()) - 1e-12).mean())
    return (
        f"{args.a}: {int((a >= 1).sum())}/{len(a)}, {args.b}: {int((b >= 1).sum())}/{len(b)}; "
        f"b = {won}, c = {lost}, McNemar p = {mcnemar_exact(won, lost):.2g}; "
        f"progress {difference.mean():+.3f} (sign-flip p = {p_progress:.2g})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("eval")
    run.add_argument("checkpoint", type=Path)
    run.add_argument("--task", required=True)
    run.add_argument("--trials", type=int, default=20)
    run.add_argument("--seed", type=int, default=0, help="training seed index (selects trial states)")
    run.add_argument("--eval-seed-start", type=int, default=1_000_000)
    run.add_argument("--randomization", type=float, default=0.1)
    run.add_argument("--execute", type=int, default=8)
    run.add_argument("--flow-steps", type=int, default=0, help="0: the checkpoint's")
    run.add_argument("--zero-noise", action="store_true")
    run.add_argument("--name", default="", help="the line's name for compare (default: the path)")
    snap = commands.add_parser("snapshot")
    snap.add_argument("last", type=Path)
    snap.add_argument("--out", type=Path, required=True)
    watching = commands.add_parser("watch")
    watching.add_argument("work_dir", type=Path)
    watching.add_argument("--steps", type=int, nargs="+", required=True)
    watching.add_argument("--out", type=Path, required=True)
    watching.add_argument("--poll", type=float, default=10.0, help="seconds between looks")
    pair = commands.add_parser("compare")
    pair.add_argument("results", type=Path)
    pair.add_argument("a")
    pair.add_argument("b")
    args = parser.parse_args()
    if args.command == "eval":
        print(json.dumps(evaluate(args)))
    elif args.command == "snapshot":
        print("\n".join(map(str, snapshot(args))))
    elif args.command == "watch":
        watch(args)
    else:
        print(compare(args))


if __name__ == "__main__":
    main()
