"""Validation L_fm of fine-tuning runs side by side, and paired differences (prints figures).

    python studies/validation_pairs.py RUN_ROOT [--base pi0 --other pamae_pi0] [--all-seeds]

RUN_ROOT holds runs as RUN_ROOT/{protocol}/{method}/seed0/train (as docs/protocol.md's study
laid them out; a results/{scale}/methods folder works too, with protocol = "methods"). For each
run: val_fm at step 0 and at the end (task average, raw action units), per task at the end; for
each protocol: OTHER - BASE per held-out frame (same frames, noise and tau), averaged per
episode, with a percentile bootstrap over the held-out episodes within task (seed 0; with
--all-seeds every seed's runs, paired within seed and resampled within (task, seed): it covers
which demos were held out, not the spread of training seeds).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from pamae.common.table_digest import read_verified
from pamae.reporting.metrics import stratified_bootstrap

RESAMPLES = 4000


def run_rows(root: Path, all_seeds: bool = False) -> tuple[pd.DataFrame, dict[tuple[str, str], pd.DataFrame]]:
    rows, frames = [], {}
    for run in sorted(root.glob("*/*/seed*/train" if all_seeds else "*/*/seed0/train")):
        protocol, method, seed = run.parts[-4], run.parts[-3], int(run.parts[-2].removeprefix("seed"))
        table = read_verified(run / "validation_frames.parquet").to_pandas().assign(seed=seed)
        frames[(protocol, method)] = pd.concat([frames.get((protocol, method)), table], ignore_index=True)
        if seed != 0:
            continue
        curve = pd.read_csv(run / "validation.csv")
        overall = curve[curve["task"] == "all"].set_index("step")["val_fm"]
        last = curve[curve["step"] == overall.index[-1]].set_index("task")["val_fm"]
        rows.append(
            {
                "protocol": protocol,
                "method": method,
                "start": overall.iloc[0],
                "end": overall.iloc[-1],
                "steps": overall.index[-1],
                "end/start": overall.iloc[-1] / overall.iloc[0],
                **{f"end {task}": value for task, value in last.items() if task != "all"},
            }
        )
    return pd.DataFrame(rows), frames


def paired_difference(
    other: pd.DataFrame, base: pd.DataFrame, seed: int = 0
) -> tuple[float, float, float, float]:
    """(difference, ci_low, ci_high, base) of the task-averaged val_fm (base: pi0's, say)."""
    merged = other.merge(base, on=["seed", "task", "episode", "frame"], suffixes=("_other", "_base"))
    merged["d"] = merged["val_fm_other"] - merged["val_fm_base"]
    episodes = merged.groupby(["seed", "task", "episode"]).agg(d=("d", "mean"), base=("val_fm_base", "mean"))
    episodes = episodes.reset_index()
    result = stratified_bootstrap(
        episodes["d"], episodes["task"], episodes["seed"], seed=seed, n_resamples=RESAMPLES
    )
    base_value = float(episodes.groupby("task")["base"].mean().mean())
    return result.estimate, result.low, result.high, base_value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path)
    parser.add_argument("--base", default="pi0")
    parser.add_argument("--other", default="pamae_pi0")
    parser.add_argument("--all-seeds", action="store_true", help="pair every seed's runs, not seed 0's")
    args = parser.parse_args()
    table, frames = run_rows(args.root, args.all_seeds)
    print(table.round(5).to_string(index=False))
    for protocol in sorted({p for p, _ in frames}):
        if (protocol, args.base) in frames and (protocol, args.other) in frames:
            d, low, high, base = paired_difference(
                frames[(protocol, args.other)], frames[(protocol, args.base)]
            )
            print(
                f"{protocol}: {args.other} - {args.base} val_fm = {d:+.5f} "
                f"[{low:+.5f}, {high:+.5f}] ({100 * d / base:+.2f}% [{100 * low / base:+.2f}%, "
                f"{100 * high / base:+.2f}%] of {args.base}'s)"
            )


if __name__ == "__main__":
    main()
