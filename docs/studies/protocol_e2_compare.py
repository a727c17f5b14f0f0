"""E = 2 against the protocol's E = 8 on the cpu run's policies, paired per trial state: per task
and pooled success, discordant pairs, exact McNemar p (docs/protocol.md, "The grounding recipe in
the protocol").

    python docs/studies/protocol_e2_compare.py RESULTS E2_DIR [METHOD ...]
    python docs/studies/protocol_e2_compare.py docs/studies/grounding_protocol docs/studies/grounding_protocol

RESULTS: the run's results/cpu (its E = 8 episode tables), or a folder of copies named
METHOD_e8_TASK.parquet (docs/studies/grounding_protocol/, kept because the run's own tables are
re-evaluated at E = 2).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd
from scipy.stats import binomtest

TASKS = ("cup_upright", "drawer_cycle", "lid_open", "shelf_insert", "table_cleaning")


def paired(results: Path, e2: Path, method: str) -> pd.DataFrame:
    rows = []
    for task in TASKS:
        copy = results / f"{method}_e8_{task}.parquet"
        e8 = pd.read_parquet(
            copy if copy.exists() else results / "methods" / method / "seed0" / "eval" / f"{task}.parquet"
        )
        two = pd.read_parquet(e2 / f"{method}_e2_{task}.parquet")
        if not (e8["env_seed"].to_numpy() == two["env_seed"].to_numpy()).all():
            raise ValueError(f"{method} {task}: the two tables are not of the same trial states")
        success = {"e8": e8["success"].to_numpy(), "e2": two["success"].to_numpy()}
        rows.append(pd.DataFrame({"task": task, **success}))
    return pd.concat(rows)


def summary(table: pd.DataFrame) -> str:
    b = int((table.e2 & ~table.e8).sum())
    c = int((~table.e2 & table.e8).sum())
    p = binomtest(b, b + c, 0.5).pvalue if b + c else 1.0
    return f"E=8 {100 * table.e8.mean():.1f}  E=2 {100 * table.e2.mean():.1f}  b={b} c={c} p={p:.2g}"


def main() -> None:
    results, e2 = Path(sys.argv[1]), Path(sys.argv[2])
    for method in sys.argv[3:] or ["pi0", "pamae_pi0"]:
        try:
            table = paired(results, e2, method)
        except FileNotFoundError as err:
            print(f"{method}: {err}")
            continue
        for task, part in table.groupby("task"):
            print(f"{method:10s} {task:15s} {summary(part)}")
        print(f"{method:10s} {'all':15s} {summary(table)}")


if __name__ == "__main__":
    main()
