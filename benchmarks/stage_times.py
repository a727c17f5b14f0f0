"""Wall and CPU time per workflow stage, from the Snakemake `benchmark:` file of every job.

    python benchmarks/stage_times.py [--results results/cpu]

Each rule writes results/{scale}/benchmarks/{stage}/.../*.tsv (one row: `s` = job wall time,
`cpu_time`); this sums them per stage. Summed job wall time is not the DAG's elapsed time when
jobs run side by side: time the whole run with `time make reproduce` for that.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd


def stage_times(results: Path) -> pd.DataFrame:
    """One row per stage: jobs, summed wall and CPU minutes, and the longest job."""
    root = Path(results) / "benchmarks"
    files = sorted(root.glob("*/**/*.tsv"))
    if not files:
        raise FileNotFoundError(f"no benchmark files under {root}; run the workflow first")
    rows = []
    for path in files:
        job = pd.read_csv(path, sep="\t").iloc[-1]
        rows.append({"stage": path.relative_to(root).parts[0], "s": job["s"], "cpu_time": job["cpu_time"]})
    jobs = pd.DataFrame(rows)
    table = jobs.groupby("stage", sort=False).agg(
        jobs=("s", "size"), wall_min=("s", "sum"), cpu_min=("cpu_time", "sum"), longest_min=("s", "max")
    )
    table[["wall_min", "cpu_min", "longest_min"]] /= 60.0
    return table.round(1)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--results", type=Path, default=Path("results/cpu"), help="results/{scale} directory")
    args = parser.parse_args()
    table = stage_times(args.results)
    print(table.to_string())
    print(f"total: {table['wall_min'].sum():.1f} min summed job wall, {table['cpu_min'].sum():.1f} min CPU")


if __name__ == "__main__":
    main()
