"""LeRobot's ACT (one per task, `docs/studies/act_all_tasks.sh`) against the protocol's policies
on the same trial states, paired per episode: per task and pooled, success with its Wilson
interval, the discordant pairs, exact McNemar p and the exact 80%-power MDE at the observed
discordance (docs/references.md, "An external reference").

    python docs/studies/act_compare.py ACT_DIR OTHER_DIR [--execute E] [--methods METHOD ...]
    python docs/studies/act_compare.py docs/studies/act_lerobot docs/studies/grounding_protocol
    python docs/studies/act_compare.py docs/studies/act_lerobot/e8 docs/studies/grounding_protocol --execute 8

ACT_DIR holds TASK.parquet (method act_lerobot); OTHER_DIR METHOD_eE_TASK.parquet, the seed-0
tables of the cpu protocol's fine-tunes re-planning every E actions (default 2; methods pi0 and
pamae_pi0).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from pamae.reporting.metrics import mcnemar_exact, minimum_detectable_difference, wilson_interval

TASKS = ("cup_upright", "drawer_cycle", "lid_open", "shelf_insert", "table_cleaning")


def paired(act_dir: Path, other_dir: Path, method: str, execute: int) -> pd.DataFrame:
    """One row per trial state of the tasks ACT has a table for: both successes."""
    rows = []
    for task in TASKS:
        path = act_dir / f"{task}.parquet"
        if not path.exists():
            continue
        act, other = pd.read_parquet(path), pd.read_parquet(other_dir / f"{method}_e{execute}_{task}.parquet")
        if act["env_seed"].tolist() != other["env_seed"].tolist():
            raise ValueError(f"{path} and {method}'s {task} table are not of the same trial states")
        rows.append(pd.DataFrame({"task": task, "act": act["success"].to_numpy(), "other": other["success"]}))
    if not rows:
        raise FileNotFoundError(f"no TASK.parquet in {act_dir}")
    return pd.concat(rows, ignore_index=True)


def summary(table: pd.DataFrame) -> str:
    n, wins = len(table), int(table.act.sum())
    low, high = wilson_interval(wins, n)
    b, c = int((table.act & ~table.other).sum()), int((~table.act & table.other).sum())
    mde = minimum_detectable_difference(n, (b + c) / n)
    return (
        f"ACT {100 * wins / n:5.1f} [{100 * low:.1f}, {100 * high:.1f}]"
        f"  other {100 * table.other.mean():5.1f}"
        f"  b={b:2d} c={c:2d} p={mcnemar_exact(b, c):.2g}  MDE {100 * mde:.1f}  (n={n})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("act_dir", type=Path)
    parser.add_argument("other_dir", type=Path)
    parser.add_argument("--execute", type=int, default=2, help="the other tables' E (default 2)")
    parser.add_argument("--methods", nargs="+", default=["pi0", "pamae_pi0"])
    args = parser.parse_args()
    for method in args.methods:
        table = paired(args.act_dir, args.other_dir, method, args.execute)
        for task, part in table.groupby("task"):
            print(f"ACT vs {method:10s} {task:15s} {summary(part)}")
        print(f"ACT vs {method:10s} {'all':15s} {summary(table)}")


if __name__ == "__main__":
    main()
