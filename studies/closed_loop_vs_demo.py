"""Where does a policy leave the demonstration? Closed loop from a demo's own start state.

    python studies/closed_loop_vs_demo.py --policy results/cpu/methods/pi0/seed0/train/model.pt \
        [--task shelf_insert] [--episode 0] [--every 10] [--max-steps N]

Runs the policy as `pamae eval` does (chunks of H, the first `--execute` executed) from the
initial state of one recorded demo, then prints, every `--every` steps, the end-effector's
distance to the demo at the same step and to the nearest point of the demo's path (with that
point's frame index), and both gripper openings. A policy that tracks the path but falls
behind shows a small nearest distance and a lagging frame index; one that drifts off it shows
both distances growing. Reads the rendered store's episode table and frames (no images).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from pamae.data.store import read_store
from pamae.evaluation.engine import run_episode
from pamae.models.policy import load_policy
from pamae.tasks import make_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True)
    parser.add_argument("--task", default="shelf_insert")
    parser.add_argument("--store", type=Path, default=None, help="default: results/cpu/rendered/TASK")
    parser.add_argument("--episode", type=int, default=0, help="row of the store's episode table")
    parser.add_argument("--execute", type=int, default=8)
    parser.add_argument("--every", type=int, default=10, help="print every this many steps")
    parser.add_argument("--max-steps", type=int, default=None, help="default: the task's time limit")
    args = parser.parse_args()
    torch.set_num_threads(1)
    store = read_store(
        args.store or Path("results/cpu/rendered") / args.task,
        columns=["episode_index", "frame_index", "observation.eef_pos", "observation.gripper"],
    )
    episode = store.episodes.iloc[args.episode]
    frames = store.frames[store.frames["episode_index"] == episode["episode_index"]]
    frames = frames.sort_values("frame_index")
    demo_eef = np.stack(frames["observation.eef_pos"].to_numpy())
    demo_gripper = frames["observation.gripper"].to_numpy()
    randomization = store.info["env_args"]["env_kwargs"].get("randomization", 1.0)
    policy = load_policy(args.policy)
    env = make_env(args.task, camera_size=policy.image_size, randomization=randomization)
    log = run_episode(env, policy, int(episode["seed"]), args.execute, args.max_steps or env.horizon)
    env.close()
    print(
        f"{args.task}, demo episode {int(episode['episode_index'])} (seed {int(episode['seed'])}, "
        f"{len(frames)} steps): policy success {log.success} after {log.steps} steps"
    )
    print("  step  to demo(t)  to nearest demo point (frame)  g policy  g demo(t)")
    for t in range(0, log.steps, args.every):
        same = min(t, len(frames) - 1)
        gaps = np.linalg.norm(demo_eef - log.eef_pos[t], axis=1)
        nearest = int(np.argmin(gaps))
        print(
            f"  {t:4d}  {100 * np.linalg.norm(log.eef_pos[t] - demo_eef[same]):6.1f} cm  "
            f"{100 * gaps[nearest]:6.1f} cm ({nearest:4d})            "
            f"{log.gripper[t]:6.2f}  {demo_gripper[same]:8.2f}"
        )


if __name__ == "__main__":
    main()
