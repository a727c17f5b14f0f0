"""The diagnostics of docs/diagnostics.md: what the studies' runs show, printed.

The runs are workflow rules (workflow/rules/diagnostics.smk, never part of `all`), on the
stores of a workflow run at the same scale:

    # pi0 whose backbone also reads the simulator's object state, and PAMAE on it
    snakemake -c2 privileged --config scale=cpu
    # pi0.5's design choices one at a time, at diagnostics.pi05_pretrain_steps of pretraining
    snakemake -c2 pi05_study --config scale=cpu
    python studies/diagnostics.py compare --results results/cpu
    # how quantile and z-score normalization scale each action dimension (any checkpoint)
    python studies/diagnostics.py normalization --checkpoint results/cpu/pretrain/pi05/model.pt

They write beside the workflow's outputs, never into them: privileged, `<results>/env_state/
{pretrain_demos,demos}/<task>.parquet`, then the usual layout `<results>/pretrain/pi0_privileged`
and `<results>/methods/<m>/seed<s>/{train,eval}` for m in pi0_privileged, pamae_pi0_privileged,
paired with the workflow's own pi0 and pamae_pi0 on the same trial states; pi05_study,
`<results>/diagnostics/pi05_steps<N>/{config.yaml, pretrain/<b>, methods/<b>/seed<seed>/
{train,eval}}`. `compare` prints success per task with the paired difference
(`pamae.reporting.claims.paired_comparison`), the difference of the privileged and the reported
backbone's PAMAE gains on the trials they share (`pamae.reporting.claims.paired_interaction`),
and validation L_fm.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from pamae.models.checkpoint import load_checkpoint
from pamae.reporting.claims import Comparison, Interaction, paired_comparison, paired_interaction
from pamae.reporting.tables import load_tables

# (better, worse): what each paired comparison asks
PAIRS = (
    ("pi0_privileged", "pi0"),
    ("pamae_pi0_privileged", "pi0_privileged"),
    ("pamae_pi0", "pi0"),
    ("pi05_zscore_actions", "pi05"),
    ("pi05_state_expert", "pi05"),
    ("pi05_fused_time", "pi05"),
    ("pi0", "pi05"),
)
# (first, second): does the first comparison's gain differ from the second's (same trial states)?
INTERACTIONS = ((("pamae_pi0_privileged", "pi0_privileged"), ("pamae_pi0", "pi0")),)


def success_table(results: Path) -> pd.DataFrame:
    files = sorted((results / "methods").glob("*/seed*/eval/*.parquet"))
    return load_tables([f for f in files if not f.name.endswith(".routing.parquet")])


def validation_rows(root: Path) -> pd.DataFrame:
    rows = []
    for curve_file in sorted(root.glob("methods/*/seed*/train/validation.csv")):
        curve = pd.read_csv(curve_file)
        overall = curve[curve["task"] == "all"].set_index("step")["val_fm"]
        rows.append(
            {
                "method": curve_file.parts[-4],
                "seed": curve_file.parts[-3],
                "val_fm start": overall.iloc[0],
                "val_fm end": overall.iloc[-1],
            }
        )
    return pd.DataFrame(rows)


def compare(args: argparse.Namespace) -> None:
    workflow = success_table(args.results)
    roots = [(args.results, workflow, "workflow and privileged runs")]
    for study_root in sorted(args.results.glob("diagnostics/pi05_steps*")):
        study = success_table(study_root)
        if not study.empty and not workflow.empty:  # the workflow's pi0 on the same (seed 0) trial states
            study = pd.concat([study, workflow[(workflow["method"] == "pi0") & (workflow["seed"] == 0)]])
        roots.append((study_root, study, f"pi0.5 study ({study_root.name})"))
    for root, episodes, what in roots:
        print(f"\n== {what} ==")
        if not episodes.empty:
            print_success(episodes)
        table = validation_rows(root)
        if not table.empty:
            print("held-out validation L_fm (raw action units, task average):")
            print(table.to_string(index=False))


def print_success(episodes: pd.DataFrame) -> None:
    print("success (%) per task, over the seeds evaluated:")
    rate = episodes.pivot_table(index="method", columns="task", values="success", aggfunc="mean") * 100
    rate["average"] = rate.mean(axis=1)
    counts = episodes.groupby("method").size().rename("episodes")
    print(pd.concat([rate.round(1), counts], axis=1).to_string())
    for better, worse in PAIRS:
        result = paired_comparison(episodes, better, worse)
        if result is None:
            continue
        print(f"{better} - {worse}: {describe(result)}")
        for task, rows in episodes.groupby("task"):
            per_task = paired_comparison(rows, better, worse)
            if per_task is not None:
                print(f"    {task}: {describe(per_task)}")
    for first, second in INTERACTIONS:
        result = paired_interaction(episodes, first, second)
        if result is not None:
            print(f"({' - '.join(first)}) - ({' - '.join(second)}): {describe_interaction(result)}")


def describe(result: Comparison) -> str:
    return (
        f"{100 * result.difference:+.1f} points [{100 * result.ci_low:+.1f}, {100 * result.ci_high:+.1f}], "
        f"McNemar p = {result.p_value:.2g}, MDE {100 * result.mde:.1f} ({result.pairs} matched episodes)"
    )


def describe_interaction(result: Interaction) -> str:
    return (
        f"{100 * result.difference:+.1f} points [{100 * result.ci_low:+.1f}, {100 * result.ci_high:+.1f}] "
        f"({100 * result.first:+.1f} against {100 * result.second:+.1f}), sign-flip p = {result.p_value:.2g} "
        f"({result.trials} trials shared by the four)"
    )


ACTION_NAMES = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")


def normalization(args: argparse.Namespace) -> None:
    """Per action dimension, the pretraining data's statistics that both normalizations use:
    quantile's half-range (q99 - q01) / 2 in standard deviations says how much more a dimension
    is compressed, relative to the unit flow noise and the loss, than under z-score."""
    stats = load_checkpoint(args.checkpoint)["normalizer"]["stats"]["action"]
    table = pd.DataFrame({k: stats[k].numpy() for k in ("mean", "std", "q01", "q99")}, index=ACTION_NAMES)
    table["half_range"] = (table["q99"] - table["q01"]) / 2
    table["half_range / std"] = table["half_range"] / table["std"]
    print(f"action statistics of {args.checkpoint} (raw units):")
    print(table.round(4).to_string())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", choices=("compare", "normalization"))
    parser.add_argument("--results", type=Path, help="compare: a workflow run's results/<scale>")
    parser.add_argument("--checkpoint", type=Path, help="normalization: a pamae checkpoint")
    args = parser.parse_args()
    needed = "checkpoint" if args.study == "normalization" else "results"
    if getattr(args, needed) is None:
        parser.error(f"{args.study} needs --{needed}")
    {"compare": compare, "normalization": normalization}[args.study](args)


if __name__ == "__main__":
    main()
