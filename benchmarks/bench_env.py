"""Env step cost: robosuite's control path vs ours (`pamae.tasks.lean_control`), and the floor.

    python benchmarks/bench_env.py [--tasks shelf_insert lid_open] [--steps 200] [--repeats 3]

For each task, in one run on one machine: zero-action `env.step`s per second through
robosuite's own per-substep control (`robot.control`, observables sampled every substep: the
code before the lean path) and through ours (with the observables off, as collection and
evaluation build their envs), and the floor, the raw `mujoco.mj_step` calls of the same
physics substeps. Goals: ours at least 3x robosuite's, and at most 3.5x the floor.
Every figure is the best of --repeats runs (the least noisy estimate on a shared machine).
"""

from __future__ import annotations

import argparse
import time

# isort: split
import pamae.tasks.sim  # noqa: F401  first: MUJOCO_GL=egl before mujoco binds its GL backend

# isort: split
import mujoco
import numpy as np

from pamae.tasks import TASK_IDS, make_env
from pamae.tasks.lean_control import robosuite_control

SEED = 1_000_000


def step_seconds(env, steps: int) -> float:
    action = np.zeros(7)
    env.reset_episode(SEED)
    started = time.perf_counter()
    for _ in range(steps):
        env.step(action)
    return time.perf_counter() - started


def floor_seconds(env, steps: int) -> float:
    """The time of the `mj_step` calls alone of `steps` env steps (same model, same substeps)."""
    substeps = round(env.control_timestep / env.model_timestep)
    model, data = env.sim.model._model, env.sim.data._data
    env.reset_episode(SEED)
    started = time.perf_counter()
    for _ in range(steps * substeps):
        mujoco.mj_step(model, data)
    return time.perf_counter() - started


def compare(task: str, steps: int, repeats: int) -> tuple[float, float, float]:
    """Best env steps/s of robosuite's path, ours and the floor; the three alternate per repeat,
    so a load that comes and goes on a shared machine hits all of them alike."""
    with robosuite_control():
        before_env = make_env(task, has_offscreen_renderer=False)
    env = make_env(task, has_offscreen_renderer=False, observations=False)
    best = [float("inf")] * 3
    for _ in range(repeats):
        with robosuite_control():  # the path is chosen at the first step after each reset
            before = step_seconds(before_env, steps)
        times = (before, step_seconds(env, steps), floor_seconds(env, steps))
        best = [min(b, t) for b, t in zip(best, times, strict=True)]
    before_env.close()
    env.close()
    return tuple(steps / t for t in best)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASK_IDS))
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"zero-action env steps/s, best of {args.repeats} x {args.steps} steps")
    print(f"{'task':16s} {'robosuite':>10s} {'ours':>10s} {'floor':>10s} {'speed-up':>9s} {'x floor':>8s}")
    for task in args.tasks:
        before, after, floor = compare(task, args.steps, args.repeats)
        ratios = f"{after / before:8.2f}x {floor / after:7.2f}x"
        print(f"{task:16s} {before:10.1f} {after:10.1f} {floor:10.1f} {ratios}")


if __name__ == "__main__":
    main()
