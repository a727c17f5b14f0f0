"""Evaluation overhead: env steps/s with a policy in the loop vs the same env with zero actions.

    python benchmarks/bench_eval.py --policy results/cpu/methods/pamae_pi0/seed0/train/model.pt \
        [--task shelf_insert] [--steps 400] [--execute 8]

The policy run includes everything evaluation does per re-plan (rendering both cameras at the
policy's image size, the backbone and flow sampling); the baseline steps the same env, seeded
the same way, with zero actions and no rendering. Goal: policy overhead under 30%. The
breakdown (rendering vs policy inference per re-plan, and per env step) says where time goes.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from pamae.eval import observe, run_episode
from pamae.models.policy import load_policy
from pamae.tasks import make_env


def zero_action_steps_per_s(env, steps: int, seed: int) -> float:
    env.reset_episode(seed)
    action = np.zeros(7)
    started = time.perf_counter()
    for _ in range(steps):
        env.step(action)
    return steps / (time.perf_counter() - started)


def per_replan_ms(env, policy, repeats: int, seed: int) -> tuple[float, float]:
    """Mean milliseconds of one observation (rendering) and one chunk prediction, same state."""
    env.reset_episode(seed)
    policy.reset(seed=seed)
    history = {"t": 0, "prev_action": None, "prev_gripper": None, "gripper": env.gripper_opening()}
    obs = observe(env, policy)
    policy.predict_chunk(obs, history)  # warm-up
    started = time.perf_counter()
    for _ in range(repeats):
        obs = observe(env, policy)
    render_ms = 1000 * (time.perf_counter() - started) / repeats
    started = time.perf_counter()
    for _ in range(repeats):
        policy.predict_chunk(obs, history)
    infer_ms = 1000 * (time.perf_counter() - started) / repeats
    return render_ms, infer_ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True)
    parser.add_argument("--task", default="shelf_insert")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--execute", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=20, help="re-plans timed for the breakdown")
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(args.policy)
    env = make_env(args.task, has_offscreen_renderer=policy.needs_images, camera_size=policy.image_size)
    baseline = zero_action_steps_per_s(env, args.steps, seed=1_000_000)
    started = time.perf_counter()
    log = run_episode(env, policy, env_seed=1_000_000, execute=args.execute, max_steps=args.steps)
    with_policy = log.steps / (time.perf_counter() - started)
    render_ms, infer_ms = per_replan_ms(env, policy, args.repeats, seed=1_000_000)
    step_ms = 1000 / baseline
    print(
        f"task {args.task}, {log.steps} steps, execute {args.execute} of each chunk, "
        f"{policy.image_size} px, method {policy.method.name}"
    )
    print(f"zero actions : {baseline:8.1f} env steps/s ({step_ms:.1f} ms per step)")
    print(f"with policy  : {with_policy:8.1f} env steps/s")
    print(f"overhead     : {100 * (baseline / with_policy - 1):8.1f} % more time per step")
    print(
        f"per re-plan  : render both cameras {render_ms:.1f} ms, predict chunk {infer_ms:.1f} ms "
        f"= {(render_ms + infer_ms) / (args.execute * step_ms):.2f} x the {args.execute} env steps it buys"
    )


if __name__ == "__main__":
    main()
