"""`pamae competence`: PAMAE(pi0) - pi0 at several competence levels of the same protocol.

A level is a fine-tuning budget (its steps); at each, both methods were fine-tuned from the
same pretraining for that many steps and evaluated on the same trial states. The question the
table answers: does PAMAE's gain appear, and grow, as the base policy becomes competent?

competence.csv         one row per level: both methods' task-averaged success and staged
                       progress, the paired difference with its stratified-bootstrap interval,
                       the exact McNemar p, the exact minimum detectable difference and the
                       verdict of the claims table's rule against the paper's claimed gain
competence_growth.csv  the gain at the highest level minus the gain at each lower one, paired
                       per trial (the same trial states at every level), with its interval and
                       the exact sign-flip p
competence.png         success of both methods against the fine-tuning budget, and the gain
                       with its interval
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from pamae.common.atomic import atomic_file  # noqa: E402
from pamae.common.settings import add_config_arguments, step_config  # noqa: E402
from pamae.reporting.claims import (  # noqa: E402
    PAPER_CLAIMS,
    paired_comparison,
    paired_interaction,
    paper_averages,
    paper_difference,
    power_at,
    verdict,
)
from pamae.reporting.metrics import task_average  # noqa: E402
from pamae.reporting.tables import Layout, load_tables, write_csv  # noqa: E402

CLAIM = PAPER_CLAIMS[0]  # PAMAE(pi0) beats its backbone pi0
PERCENT_DECIMALS = 1
GROWTH_COLUMNS = [
    *("higher", "lower", "gain_higher", "gain_lower", "growth", "ci_low", "ci_high", "p_value", "trials")
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)  # reads no setting; a bad config or scale stops it all the same
    parser.add_argument(
        "--level",
        nargs="+",
        action="append",
        required=True,
        metavar=("STEPS", "EPISODES"),
        help="a fine-tuning budget in steps, then the episode files of both methods at it (repeat)",
    )
    parser.add_argument("--paper", type=Path, default=Path("reports/paper"), help="paper's numbers")
    parser.add_argument("--out", type=Path, required=True, help="competence.csv to write")
    parser.add_argument("--growth-out", type=Path, required=True, help="competence_growth.csv to write")
    parser.add_argument("--figure", type=Path, required=True, help="competence.png to write")


def parse_levels(levels: list[list[str]]) -> dict[int, list[Path]]:
    """--level STEPS FILES... as {steps: files}, each level once and with files."""
    parsed: dict[int, list[Path]] = {}
    for level in levels:
        head, files = level[0], [Path(f) for f in level[1:]]
        if not head.isdigit() or int(head) < 1:
            raise ValueError(f"--level {head}: the first value must be a positive step count")
        if not files:
            raise ValueError(f"--level {head}: no episode files")
        if int(head) in parsed:
            raise ValueError(f"--level {head} given twice")
        parsed[int(head)] = files
    return dict(sorted(parsed.items()))


def level_episodes(levels: dict[int, list[Path]]) -> pd.DataFrame:
    """The episodes of both methods at every level, each method renamed METHOD@STEPS."""
    frames = []
    for steps, files in levels.items():
        episodes = load_tables(files)
        episodes = episodes[episodes["method"].isin([CLAIM.better, CLAIM.worse])]
        for method in (CLAIM.better, CLAIM.worse):
            if not (episodes["method"] == method).any():
                raise ValueError(f"--level {steps}: no episodes of {method} in {', '.join(map(str, files))}")
        frames.append(episodes.assign(method=episodes["method"] + f"@{steps}"))
    return pd.concat(frames, ignore_index=True)


def points(fraction: float) -> float:
    return round(100 * fraction, PERCENT_DECIMALS)


def average_of(episodes: pd.DataFrame, method: str, column: str) -> float:
    rows = episodes[episodes["method"] == method]
    return task_average(rows[column].astype(float).to_numpy(), rows["task"].to_numpy())


def compared_at(level: int) -> tuple[str, str]:
    return f"{CLAIM.better}@{level}", f"{CLAIM.worse}@{level}"


def competence_table(episodes: pd.DataFrame, steps: list[int], claimed_gain: float) -> pd.DataFrame:
    rows = []
    for level in steps:
        better, worse = compared_at(level)
        result = paired_comparison(episodes, better, worse)
        if result is None:
            raise ValueError(f"level {level}: {better} and {worse} share no trial")
        rows.append(
            {
                "level": level,
                "pi0_success": points(average_of(episodes, worse, "success")),
                "pamae_success": points(average_of(episodes, better, "success")),
                "difference": points(result.difference),
                "ci_low": points(result.ci_low),
                "ci_high": points(result.ci_high),
                "p_value": result.p_value,
                "mde": points(result.mde),
                "power_at_claim": round(power_at(result, claimed_gain / 100), 3),
                "verdict": verdict(result, claimed_gain / 100),
                "pi0_progress": round(average_of(episodes, worse, "progress"), 3),
                "pamae_progress": round(average_of(episodes, better, "progress"), 3),
                "pairs": result.pairs,
            }
        )
    return pd.DataFrame(rows)


def growth_table(episodes: pd.DataFrame, steps: list[int]) -> pd.DataFrame:
    """The gain at the highest level minus that at each lower level, on the trials they share."""
    top, rows = steps[-1], []
    for level in steps[:-1]:
        result = paired_interaction(episodes, compared_at(top), compared_at(level))
        if result is None:
            raise ValueError(f"levels {top} and {level} share no trial")
        rows.append(
            {
                "higher": top,
                "lower": level,
                "gain_higher": points(result.first),
                "gain_lower": points(result.second),
                "growth": points(result.difference),
                "ci_low": points(result.ci_low),
                "ci_high": points(result.ci_high),
                "p_value": result.p_value,
                "trials": result.trials,
            }
        )
    return pd.DataFrame(rows, columns=GROWTH_COLUMNS)


def competence_figure(table: pd.DataFrame, path: Path) -> None:
    fig, (success, gain) = plt.subplots(1, 2, figsize=(9, 3.4))
    success.plot(table["level"], table["pi0_success"], marker="o", label="pi0")
    success.plot(table["level"], table["pamae_success"], marker="s", label="PAMAE(pi0)")
    success.set(xlabel="fine-tuning steps", ylabel="success (%, task average)", ylim=(0, 100))
    success.legend()
    low, high = table["difference"] - table["ci_low"], table["ci_high"] - table["difference"]
    gain.errorbar(table["level"], table["difference"], yerr=[low, high], marker="o", capsize=4)
    gain.axhline(0, color="grey", lw=0.8)
    gain.set(xlabel="fine-tuning steps", ylabel="PAMAE(pi0) - pi0 (points, 95% CI)")
    fig.tight_layout()
    with atomic_file(path, overwrite=True) as tmp:
        fig.savefig(tmp, dpi=120, format="png", bbox_inches="tight")
    plt.close(fig)


def run(args: argparse.Namespace) -> None:
    config, _ = step_config(args)
    claimed_gain = paper_difference(CLAIM, paper_averages(args.paper, Layout.from_config(config)))
    levels = parse_levels(args.level)
    episodes = level_episodes(levels)
    steps = list(levels)
    table = competence_table(episodes, steps, claimed_gain)
    write_csv(table, args.out)
    write_csv(growth_table(episodes, steps), args.growth_out)
    competence_figure(table, args.figure)
    print(table.to_string(index=False))
