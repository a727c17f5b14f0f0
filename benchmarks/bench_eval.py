"""Evaluation throughput: a whole evaluation job, the way before the lean control path and now.

    python benchmarks/bench_eval.py --policy results/cpu/methods/pamae_pi0/seed0/train/model.pt \
        [--task shelf_insert] [--trials 20] [--execute 8] [--randomization 0.1] [--max-steps N]

In one run on one machine, the same `pamae.evaluation.engine.evaluate` job (same trials, same policy):

- before: trials one at a time (`batch=1`), robosuite's own per-substep control and every
  robosuite observable sampled at every substep, which is what the code before the lean path did
  (it also checked success twice per step and garbage-collected the whole heap, which this
  emulation does not: it runs inside today's `evaluate`, frozen heap included; a conservative
  "before");
- now: all trials in lockstep, one policy call per re-plan, the lean control path and no
  observables (the defaults of `pamae eval`);
- zero actions: the same number of env steps in the same envs with zero actions and no
  policy, so "policy overhead" is what the policy (rendering + inference) adds to stepping.

Also checks that both ways give the same episode table (they must: the physics is bitwise the
same and a trial's actions do not depend on its batch). Goals: at least 3x the episodes per
second of before; policy overhead under 30%. The breakdown says where the job's time goes.

Rendering: `--rounds` times, taking turns, the "now" job and the same job with robosuite's
renderer (env 0 owns robosuite's offscreen context, the others borrow it, one `sim.render`
per camera: evaluation's rendering before the shared `CameraRenderer`); the last lines give
each round's rendering seconds both ways, their ratio, the envs' building seconds (where
robosuite's context is built; the shared renderer builds its own at its first render, once per
process) and the policy overhead of both jobs over that round's zero-action run (the episode
tables must be the same: the images are).
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections import defaultdict
from contextlib import contextmanager

import numpy as np
import torch

import pamae.evaluation.engine
from pamae.common.config import load_config
from pamae.evaluation.engine import evaluate
from pamae.models.policy import Policy, load_policy
from pamae.tasks.base import PamaeTask, mujoco_default_geometry
from pamae.tasks.lean_control import robosuite_control

CONFIG = load_config()  # the default scale's phase labeler, trial seeds and randomization
THRESHOLDS = CONFIG["phase_labels"]
EVAL_SEED_START = CONFIG["eval_seed_start"]


@contextmanager
def before_issue_14():
    """robosuite's control path and observables on, in every env built and stepped inside."""
    make_env = pamae.evaluation.engine.make_env
    pamae.evaluation.engine.make_env = lambda *args, **kwargs: make_env(
        *args, **{**kwargs, "observations": True}
    )
    try:
        with robosuite_control():
            yield
    finally:
        pamae.evaluation.engine.make_env = make_env


@contextmanager
def robosuite_rendering():
    """Evaluation's rendering before the shared renderer, in every job run inside."""
    make_eval_envs, render_cameras = pamae.evaluation.engine.make_eval_envs, PamaeTask.render_cameras

    def own_and_borrowed(task_id: str, count: int, policy, randomization: float) -> list[PamaeTask]:
        envs = []
        for index in range(count):
            env = pamae.evaluation.engine.make_env(
                task_id, has_offscreen_renderer=policy.needs_images and index == 0,
                camera_size=int(policy.image_size), randomization=randomization, observations=False,
            )  # fmt: skip
            if policy.needs_images and index > 0:
                env.borrow_renderer(envs[0])
            envs.append(env)
        return envs

    pamae.evaluation.engine.make_eval_envs = own_and_borrowed
    PamaeTask.render_cameras = PamaeTask.robosuite_camera_images
    try:
        yield
    finally:
        pamae.evaluation.engine.make_eval_envs, PamaeTask.render_cameras = make_eval_envs, render_cameras


@contextmanager
def timed(seconds: dict[str, float], calls: dict[str, int]):
    """Accumulate the time spent in env.step, rendering and the policy call into `seconds`, and
    how many (outermost) calls each took into `calls`."""
    patched = [(PamaeTask, "step", "env steps"), (PamaeTask, "render_cameras", "rendering")]
    patched += [(PamaeTask, "robosuite_camera_images", "rendering")]
    patched += [
        (Policy, "predict_chunks", "policy inference"),
        (pamae.evaluation.engine, "make_eval_envs", "env building"),
    ]
    originals, running = [], set()
    for owner, name, label in patched:
        original = getattr(owner, name)
        originals.append((owner, name, original, name in vars(owner)))

        def wrapper(*args, _original=original, _label=label, **kwargs):
            if _label in running:  # a nested call (a borrowed renderer renders through its owner)
                return _original(*args, **kwargs)
            running.add(_label)
            calls[_label] += 1
            started = time.perf_counter()
            try:
                return _original(*args, **kwargs)
            finally:
                seconds[_label] += time.perf_counter() - started
                running.discard(_label)

        setattr(owner, name, wrapper)
    try:
        yield
    finally:
        for owner, name, original, own in originals:
            if own:
                setattr(owner, name, original)
            else:  # inherited: drop the wrapper, do not pin the base's function on the subclass
                delattr(owner, name)


def job(policy, args, batch: int) -> tuple[float, object, dict[str, float], dict[str, int]]:
    seconds: dict[str, float] = defaultdict(float)
    calls: dict[str, int] = defaultdict(int)
    started = time.perf_counter()
    with timed(seconds, calls):
        episodes, _ = evaluate(
            policy, args.task, 0, args.trials, EVAL_SEED_START, args.execute, THRESHOLDS,
            show_progress=False, max_steps=args.max_steps, randomization=args.randomization, batch=batch,
        )  # fmt: skip
    return time.perf_counter() - started, episodes, seconds, calls


def zero_action_seconds(policy, args, steps_per_trial: list[int]) -> float:
    """Step the job's envs (built as evaluation builds them) through the same step counts."""
    envs = pamae.evaluation.engine.make_eval_envs(args.task, 1, policy, args.randomization)
    action = np.zeros(7)
    started = time.perf_counter()
    for trial, steps in enumerate(steps_per_trial):
        envs[0].reset_episode(EVAL_SEED_START + trial)
        for _ in range(steps):
            envs[0].step(action)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True)
    parser.add_argument("--task", default="shelf_insert")
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--execute", type=int, default=8)
    randomization = CONFIG["scales"][CONFIG["scale"]]["data"]["randomization"]
    parser.add_argument(
        "--randomization", type=float, default=randomization, help="default: the config's default scale's"
    )
    parser.add_argument("--max-steps", type=int, default=None, help="default: the task's time limit")
    parser.add_argument("--batch", type=int, default=None, help="trials in lockstep now (default: all)")
    parser.add_argument("--rounds", type=int, default=1, help="now / robosuite-renderer job pairs")
    parser.add_argument(
        "--default-geometry-before",
        action="store_true",
        help="the robosuite-renderer jobs also draw MuJoCo's default geometry (evaluation before "
        "2026-12-22; the images, so the episode tables, may then differ)",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(args.policy)
    with before_issue_14():
        before_s, before, _, _ = job(policy, args, batch=1)
    now_s, now, parts, calls = job(policy, args, batch=args.batch or args.trials)
    zero_s = zero_action_seconds(policy, args, now["steps"].tolist())
    steps = int(now["steps"].sum())
    print(
        f"task {args.task}, {args.trials} trials, {steps} env steps, execute {args.execute}, "
        f"{policy.image_size} px, method {policy.method.name}, batch {args.batch or args.trials}; "
        f"same episode table: {before.equals(now)}"
    )
    print(f"before : {before_s:7.1f} s  {args.trials / before_s:6.3f} episodes/s")
    print(f"now    : {now_s:7.1f} s  {args.trials / now_s:6.3f} episodes/s  ({before_s / now_s:.2f}x)")
    in_loop = now_s - parts["env building"]
    print(
        f"zero actions, same steps: {zero_s:.1f} s; now without building its envs {in_loop:.1f} s: "
        f"policy overhead {100 * (in_loop / zero_s - 1):.0f}%"
    )
    other = now_s - sum(parts.values())
    print(
        "now, where the time goes: "
        + ", ".join(f"{label} {value:.1f} s" for label, value in parts.items())
        + f", the rest (env building, logs, tables) {other:.1f} s"
    )
    same, lines = True, []
    before_geometry = mujoco_default_geometry if args.default_geometry_before else contextlib.nullcontext
    for index in range(args.rounds):
        with robosuite_rendering(), before_geometry():
            old_s, old, old_parts, old_calls = job(policy, args, batch=args.batch or args.trials)
        if index:  # round 0 reuses the "now" job and the zero-action run above
            now_s, now, parts, calls = job(policy, args, batch=args.batch or args.trials)
            zero_s = zero_action_seconds(policy, args, now["steps"].tolist())
        same = same and old.equals(now)
        overhead = 100 * ((now_s - parts["env building"]) / zero_s - 1)
        old_overhead = 100 * ((old_s - old_parts["env building"]) / zero_s - 1)
        ratio = old_parts["rendering"] / max(parts["rendering"], 1e-9)
        per_pair = [
            1e3 * p["rendering"] / max(c["rendering"], 1) for p, c in ((old_parts, old_calls), (parts, calls))
        ]
        lines.append(
            f"round {index}: rendering robosuite {old_parts['rendering']:.3f} s, shared renderer "
            f"{parts['rendering']:.3f} s ({ratio:.2f}x; per pair {per_pair[0]:.2f} / {per_pair[1]:.2f} ms, "
            f"{per_pair[0] / max(per_pair[1], 1e-9):.2f}x); env building {old_parts['env building']:.1f} s, "
            f"{parts['env building']:.1f} s; policy overhead robosuite {old_overhead:.0f}%, "
            f"now {overhead:.0f}%"
        )
    geometry = ", robosuite's on MuJoCo's default geometry" if args.default_geometry_before else ""
    print(f"rendering, {args.rounds} round(s) taking turns{geometry}; same episode table: {same}")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
