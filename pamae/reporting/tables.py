"""The tables of `pamae report` (pamae.reporting.report), built from the per-episode and per-chunk
Parquet files of `pamae eval`: success cells with Wilson intervals, task averages with an
episode bootstrap, Tables I and II, the routing table, and which methods they show (Layout,
from the config's `report:` block).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pamae.common.atomic import atomic_file
from pamae.common.config import methods_of_kind
from pamae.common.table_digest import read_verified
from pamae.reporting.claims import BOOTSTRAP_SEED, EPISODE_KEYS
from pamae.reporting.metrics import (
    constant_router_run_length,
    label_router_pcp,
    label_router_run_length,
    mean_run_length,
    normalized_mutual_information,
    phase_conditioned_dominance_purity,
    stratified_bootstrap,
    wilson_interval,
)

TASK_COLUMNS = {
    "table_cleaning": "T.C.",
    "drawer_cycle": "D.C.",
    "lid_open": "L.O.",
    "shelf_insert": "S.I.",
    "cup_upright": "C.U.",
}


@dataclass(frozen=True)
class Layout:
    """What the report shows: Table I's rows and Table II's columns (method -> label, in order;
    the config's report.table1 and report.table2), the PAMAE variants of the routing table and
    Table I's reference rows (reference -> label, report.references)."""

    table1: dict[str, str]
    table2: dict[str, str]
    pamae: tuple[str, ...]
    references: dict[str, str] = field(default_factory=dict)

    @classmethod
    def from_config(cls, config: dict) -> Layout:
        report = config["report"]
        return cls(
            dict(report["table1"]),
            dict(report["table2"]),
            tuple(methods_of_kind(config, "pamae")),
            dict(report.get("references", {})),
        )


def success_cells(episodes: pd.DataFrame) -> pd.DataFrame:
    """Long table: one row per (method, task) with the rate and its Wilson interval."""
    rows = []
    for (method, task), group in episodes.groupby(["method", "task"], sort=False):
        successes, trials = int(group["success"].sum()), len(group)
        low, high = wilson_interval(successes, trials)
        rows.append(
            {
                "method": method,
                "task": task,
                "successes": successes,
                "trials": trials,
                "rate": successes / trials,
                "ci_low": low,
                "ci_high": high,
            }
        )
    return pd.DataFrame(rows)


def method_averages(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per method: the task average and its episode bootstrap interval stratified by (task, seed).

    Training seeds share one pretraining and there are few of them, so the interval is over the
    sampling of trial states given the trained policies, never over seeds.
    """
    rows = []
    for method in episodes["method"].unique():
        chosen = episodes[episodes["method"] == method]
        result = stratified_bootstrap(
            chosen["success"].astype(np.float64), chosen["task"], chosen["seed"], seed=BOOTSTRAP_SEED
        )
        rows.append(
            {
                "method": method,
                "avg": result.estimate,
                "ci_low": result.low,
                "ci_high": result.high,
                "seeds": chosen["seed"].nunique(),
                "episodes": len(chosen),
            }
        )
    return pd.DataFrame(rows)


def percent_table(cells: pd.DataFrame, averages: pd.DataFrame, methods: dict[str, str]) -> pd.DataFrame:
    """Method rows x task columns in percent, with the task average as Avg."""
    rates = cells.pivot(index="method", columns="task", values="rate")
    present = [m for m in methods if m in rates.index]
    table = (100 * rates.reindex(index=present, columns=list(TASK_COLUMNS))).rename(columns=TASK_COLUMNS)
    table["Avg."] = 100 * averages.set_index("method").loc[present, "avg"]
    table.index = [methods[m] for m in present]
    return table.round(1)


METHOD, REFERENCE = "method", "reference"  # table1.csv's `kind` column


def table1(
    cells: pd.DataFrame,
    averages: pd.DataFrame,
    rows: dict[str, str],
    references: dict[str, str] | None = None,
) -> pd.DataFrame:
    """The methods' rows in `rows` order, then the references' (kind marks which is which)."""
    parts = []
    for kind, labels in ((METHOD, rows), (REFERENCE, references or {})):
        part = percent_table(cells, averages, labels).rename_axis("Method").reset_index()
        part.insert(1, "kind", kind)
        if kind == METHOD or len(part):
            parts.append(part)
    return pd.concat(parts, ignore_index=True)


def table2(cells: pd.DataFrame, averages: pd.DataFrame, columns: dict[str, str]) -> pd.DataFrame:
    wide = percent_table(cells, averages, columns).T
    return wide.rename_axis("Task").reset_index()


def routing_table(chunks: pd.DataFrame, methods: tuple[str, ...]) -> pd.DataFrame:
    """Run length, PCP, pair PCP and NMI per PAMAE variant, beside two reference routers on the
    same chunks: the label router (follows the phase labels: NMI 1) and the constant router (one
    expert throughout: PCP 100, NMI 0). Neither is a ceiling; NMI separates them."""
    rows = []
    for method in [m for m in methods if m in set(chunks["method"])]:
        chosen = chunks[chunks["method"] == method].sort_values([*EPISODE_KEYS, "chunk"], kind="stable")
        episodes = [g for _, g in chosen.groupby(EPISODE_KEYS)]
        dominant, phase = chosen["dominant_expert"], chosen["phase"]
        phases = [g["phase"].tolist() for g in episodes]
        constant = np.zeros(len(chosen), dtype=int)
        rows.append(
            {
                "method": method,
                "mean_run_length_chunks": mean_run_length([g["dominant_expert"].tolist() for g in episodes]),
                "PCP": 100 * phase_conditioned_dominance_purity(dominant, phase),
                "chunks": len(chosen),
                "label_router_run_length": label_router_run_length(phases),
                "label_router_pcp": 100 * label_router_pcp(phase),
                # the earlier prior design gave the pair {2y, 2y+1} of each phase equal mass
                "pcp_pairs": 100 * phase_conditioned_dominance_purity(dominant // 2, phase),
                "nmi": normalized_mutual_information(dominant, phase),
                "constant_router_run_length": constant_router_run_length(phases),
                "constant_router_pcp": 100 * phase_conditioned_dominance_purity(constant, phase),
                "constant_router_nmi": normalized_mutual_information(constant, phase),
            }
        )
    return pd.DataFrame(rows).round(3)


def write_csv(frame: pd.DataFrame, path: Path) -> None:
    with atomic_file(path, overwrite=True) as tmp:
        frame.to_csv(tmp, index=False, float_format="%.4g")


def write_text(text: str, path: Path) -> None:
    with atomic_file(path, overwrite=True) as tmp:
        tmp.write_text(text)


def load_tables(files: list[Path]) -> pd.DataFrame:
    """The rows of the evaluation or reference tables `files`, each verified against the sha256
    of its values that it recorded (a damaged one is refused, naming it)."""
    frames = [read_verified(f).to_pandas() for f in files]
    frames = [f for f in frames if len(f)]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def reference_episodes(references: pd.DataFrame, labels: dict[str, str], methods: set[str]) -> pd.DataFrame:
    """The reference episodes the layout shows; a reference named like a method is refused (its
    episodes would be pooled with the method's)."""
    if references.empty:
        return references
    clash = sorted(set(references["method"]) & methods)
    if clash:
        raise ValueError(f"--references holds episodes of {', '.join(clash)}, which are methods' names")
    return references[references["method"].isin(list(labels))]
