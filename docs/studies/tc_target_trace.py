"""Which object does a Table-Cleaning policy go to? (docs/protocol.md, "Table-Cleaning: what the
policy lacks"; a study record, run from the ladder run's clone, not part of the suite.)

    python docs/studies/tc_target_trace.py POLICY EXECUTE TRIALS [STORE]

Per trial: the closest the end-effector came to each of the four objects (cm), which object
that was and the corner it sat in, against the one the instruction names. Trial states are
`pamae eval`'s (seed 0: env seeds 1,000,000 + i) or, with STORE, its episodes' own seeds.
"""

import sys

import numpy as np
import torch

from pamae.data.store import read_store
from pamae.evaluation.engine import run_episodes
from pamae.models.policy import load_policy
from pamae.tasks import make_env
from pamae.tasks.table_cleaning import OBJECTS


def corner(xy: list[float]) -> str:
    return ("+x" if xy[0] > 0 else "-x") + ("+y" if xy[1] > 0 else "-y")


def main() -> None:
    torch.set_num_threads(1)
    policy, execute, trials = load_policy(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    env = make_env(
        "table_cleaning",
        has_offscreen_renderer=policy.needs_images,
        camera_size=policy.image_size,
        randomization=0.1,
    )
    if len(sys.argv) > 4:
        seeds = [int(s) for s in read_store(sys.argv[4], columns=["index"]).episodes["seed"][:trials]]
    else:
        seeds = [1_000_000 + i for i in range(trials)]
    closest: dict[int, list[float]] = {}

    def on_step(index: int, task) -> None:
        eef = task.eef_pos_world()
        gaps = [float(np.linalg.norm(eef - task.body_pos(item.root_body))) for item in task.items]
        closest[index] = [min(a, b) for a, b in zip(closest.get(index, [np.inf] * 4), gaps, strict=True)]

    logs = run_episodes([env], policy, seeds, execute, env.horizon, on_step=on_step)
    right = 0
    for index, log in enumerate(logs):
        env.reset_episode(seeds[index])
        target, layout = env._ep_meta["target"], env._ep_meta["object_xy"]
        gaps = closest[index]
        nearest = int(np.argmin(gaps))
        right += nearest == target
        print(
            f"trial {index}: target {OBJECTS[target].label} ({corner(layout[target])}), closest "
            f"{' '.join(f'{100 * g:5.1f}' for g in gaps)} cm, nearest {OBJECTS[nearest].label} "
            f"({corner(layout[nearest])}); success {log.success}"
        )
    print(f"nearest object is the target in {right} of {trials}")


if __name__ == "__main__":
    main()
