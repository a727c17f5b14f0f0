"""LeRobot's ACT (one per task, `docs/studies/act_all_tasks.sh`) against the protocol's policies
on the same trial states, paired per episode by the reports' own rule
(`pamae.reporting.claims.paired_comparison`): per task and pooled, both successes, ACT minus the
other with its bootstrap 95% interval, the discordant pairs, exact McNemar p and the exact
80%-power MDE (docs/references.md, "An external reference").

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

from pamae.reporting.claims import paired_comparison

TASKS = ("cup_upright", "drawer_cycle", "lid_open", "shelf_insert", "table_cleaning")
ACT = "act_lerobot"


def episodes(act_dir: Path, other_dir: Path, method: str, execute: int) -> pd.DataFrame:
    """ACT's and `method`'s episode tables of the tasks ACT has a table for, as one table."""
    tables = []
    for task in TASKS:
        path = act_dir / f"{task}.parquet"
        if path.exists():
            other = pd.read_parquet(other_dir / f"{method}_e{execute}_{task}.parquet")
            tables += [pd.read_parquet(path).assign(method=ACT), other.assign(method=method)]
    if not tables:
        raise FileNotFoundError(f"no TASK.parquet in {act_dir}")
    return pd.concat(tables, ignore_index=True)


def summary(table: pd.DataFrame, method: str) -> str:
    comparison = paired_comparison(table, ACT, method)
    if comparison is None:
        raise ValueError(f"ACT and {method} share no trial state")
    rates = table.groupby("method")["success"].mean()
    low, high = 100 * comparison.ci_low, 100 * comparison.ci_high
    return (
        f"ACT {100 * rates[ACT]:5.1f}  {method} {100 * rates[method]:5.1f}  difference"
        f" {100 * comparison.difference:+.1f} [{low:+.1f}, {high:+.1f}]"
        f"  b={comparison.better_only:2d} c={comparison.worse_only:2d} p={comparison.p_value:.2g}"
        f"  MDE {100 * comparison.mde:.1f}  (pairs {comparison.pairs})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("act_dir", type=Path)
    parser.add_argument("other_dir", type=Path)
    parser.add_argument("--execute", type=int, default=2, help="the other tables' E (default 2)")
    parser.add_argument("--methods", nargs="+", default=["pi0", "pamae_pi0"])
    args = parser.parse_args()
    for method in args.methods:
        table = episodes(args.act_dir, args.other_dir, method, args.execute)
        for task, part in table.groupby("task"):
            print(f"ACT vs {method:10s} {task:15s} {summary(part, method)}")
        print(f"ACT vs {method:10s} {'all':15s} {summary(table, method)}")


if __name__ == "__main__":
    main()
