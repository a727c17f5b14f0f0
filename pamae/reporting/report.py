"""`pamae report`: the paper's tables, our routing analysis and the comparison, from eval outputs.

Nothing here is typed by hand: every number comes from the per-episode and per-chunk Parquet
files that `pamae eval` wrote; the paper's own numbers are read from reports/paper/. Which
methods the tables show, in which order and under which names, is the config's `report:` block;
the routing analysis covers the methods of kind pamae (Layout).

    table1.csv       Method x task success (%) + Avg., as the paper's Table I; below the methods
                     (kind "method") the reference rows (kind "reference": the scripted expert
                     and the blind replay of a demo, pamae.evaluation.references, on the same trial states;
                     the config's report.references), which never enter a claim
    table2.csv       task x ablation success (%) + Avg., as the paper's Table II
    success.csv      long form: successes, trials, rate, Wilson 95% interval per (method, task),
                     the references' rows included
    averages.csv     per-method (and per-reference) average over tasks with an episode-level
                     bootstrap 95% interval stratified by (task, seed): it covers trial
                     sampling, not training seeds
    claims.csv       each of the paper's claims (and a positive control) as a paired comparison
                     per matched episode (pamae.reporting.claims): difference, bootstrap interval, exact
                     McNemar p, the exact MDE and power at the claimed gain, the verdict, and the
                     difference on each training seed's pairs
    routing.csv      dominant-expert run length (chunks), PCP, pair PCP and NMI per PAMAE variant,
                     beside two reference routers on the same chunks: one following the phase
                     labels, one never switching (references, not ceilings)
    comparison.md    ours beside the paper's, and the verdicts
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from pamae.common.settings import add_config_arguments, step_config
from pamae.reporting.claims import claims_table
from pamae.reporting.markdown import comparison_markdown
from pamae.reporting.tables import (
    Layout,
    load_tables,
    method_averages,
    reference_episodes,
    routing_table,
    success_cells,
    table1,
    table2,
    write_csv,
    write_text,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)  # the tables' methods and labels, the scale's name for the headings
    parser.add_argument("--episodes", type=Path, nargs="+", required=True, help="episode parquet files")
    parser.add_argument("--routing", type=Path, nargs="+", required=True, help="routing parquet files")
    parser.add_argument(
        "--references",
        type=Path,
        nargs="*",
        default=[],
        help="episode parquet files of `pamae reference` (Table I's reference rows; no claims)",
    )
    parser.add_argument("--paper", type=Path, default=Path("reports/paper"), help="paper's numbers")
    parser.add_argument("--out-dir", type=Path, default=Path("reports"), help="where tables go")


def run(args: argparse.Namespace) -> None:
    config, _ = step_config(args)
    layout = Layout.from_config(config)
    episodes = load_tables(args.episodes)
    chunks = load_tables(args.routing)
    references = reference_episodes(load_tables(args.references), layout.references, set(episodes["method"]))
    scored = pd.concat([episodes, references], ignore_index=True) if len(references) else episodes
    cells, averages = success_cells(scored), method_averages(scored)
    ours1 = table1(cells, averages, layout.table1, layout.references)
    ours2 = table2(cells, averages, layout.table2)
    routing = routing_table(chunks, layout.pamae) if len(chunks) else pd.DataFrame()
    claims = claims_table(episodes, args.paper, layout)
    out = args.out_dir
    write_csv(ours1, out / "table1.csv")
    write_csv(ours2, out / "table2.csv")
    write_csv(cells, out / "success.csv")
    write_csv(averages, out / "averages.csv")
    write_csv(claims, out / "claims.csv")
    write_csv(routing, out / "routing.csv")
    write_text(
        comparison_markdown(
            ours1, ours2, averages, routing, claims, episodes, args.paper, config["scale"], layout
        ),
        out / "comparison.md",
    )
    print(ours1.to_string(index=False))
    print(np.round(ours2.set_index("Task"), 1).to_string())
