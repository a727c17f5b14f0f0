"""The diagnostics of docs/diagnostics.md: runs them beside a workflow run, then prints.

    # pi0 whose backbone also reads the simulator's object state, and PAMAE on it
    python benchmarks/diagnostics.py privileged --results results/cpu --seeds 0 1
    # pi0.5's design choices one at a time, at a shorter pretraining (all four pretrained alike)
    python benchmarks/diagnostics.py pi05 --results results/cpu --pretrain-steps 6000
    python benchmarks/diagnostics.py compare --results results/cpu
    # how quantile and z-score normalization scale each action dimension (any checkpoint)
    python benchmarks/diagnostics.py normalization --checkpoint results/cpu/pretrain/pi05/model.pt

Both run studies read the stores of a workflow run at --results (`snakemake -c2
<results>/rendered/<task> <results>/pretrain_rendered/<task> <results>/labels/<task>.parquet`
makes them) and write beside it, never into the workflow's own outputs:
    privileged: <results>/env_state/{pretrain_demos,demos}/<task>.parquet, then the usual
                layout <results>/pretrain/pi0_privileged and <results>/methods/<m>/seed<s>/{train,eval}
                for m in pi0_privileged, pamae_pi0_privileged; paired with the workflow's own
                pi0 and pamae_pi0 on the same trial states;
    pi05:       <results>/diagnostics/pi05/{config-<steps>.yaml, pretrain/<b>, methods/<b>/seed0/train}
                for b in --backbones (pi0, pi05, pi05_zscore_actions, pi05_state_expert, pi05_fused_time;
                pretraining at --pretrain-steps, fine-tuning as the scale says): validation
                L_fm, and with --evaluate success on seed 0's trial states.
A step whose output exists is skipped, so a killed study resumes. `compare` prints success per
task with the paired difference (`pamae.reporting.claims.paired_comparison`), the difference of the
privileged and the reported backbone's PAMAE gains on the trials they share
(`pamae.reporting.claims.paired_interaction`), and validation L_fm.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import pandas as pd
import yaml

from pamae.common.config import DEFAULT_CONFIG, load_config
from pamae.models.checkpoint import load_checkpoint
from pamae.reporting.claims import Comparison, Interaction, paired_comparison, paired_interaction

PRIVILEGED = ("pi0_privileged", "pamae_pi0_privileged")
PI05_STUDY = ("pi0", "pi05", "pi05_zscore_actions", "pi05_state_expert", "pi05_fused_time")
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


def run(command: list[str], out: Path, log: Path) -> None:
    """Run one pamae step unless its output exists; its output goes to `log`."""
    if out.exists():
        print(f"exists, skipped: {out}")
        return
    log.parent.mkdir(parents=True, exist_ok=True)
    print(f"running: {' '.join(command)}", flush=True)
    with log.open("w") as handle:
        done = subprocess.run(command, stdout=handle, stderr=subprocess.STDOUT, check=False)
    if done.returncode != 0:
        sys.exit(f"failed (exit {done.returncode}): {' '.join(command)}; see {log}")


def pamae(*args: str) -> list[str]:
    return [sys.executable, "-m", "pamae", *args]


def pretrain(
    common: list[str],
    method: str,
    seed: int,
    stores: Path,
    tasks: list[str],
    out: Path,
    work: Path,
    log: Path,
    env_state: Sequence[str] = (),
) -> None:
    """`pamae train --stage pretrain` on the run's pretraining split, as the workflow's rule
    (with `env_state`: the privileged backbone's `pamae env-state` files, one per store)."""
    demos = [str(stores / "pretrain_rendered" / t) for t in tasks]
    command = ["--stage", "pretrain", "--method", method, "--seed", str(seed), "--demos", *demos]
    command += ["--env-state", *env_state] if env_state else []
    run(
        pamae(
            "train", *common, *command, "--holdout-episodes", "0", "--out", str(out), "--work-dir", str(work)
        ),
        out,
        log,
    )


def finetune(
    common: list[str],
    method: str,
    seed: int,
    init: Path,
    stores: Path,
    tasks: list[str],
    out: Path,
    work: Path,
    log: Path,
    env_state: Sequence[str] = (),
) -> None:
    """`pamae train --stage finetune` on the run's fine-tuning stores and labels, as the workflow's
    rule (`env_state` as in `pretrain`)."""
    demos = [str(stores / "rendered" / t) for t in tasks]
    labels = [str(stores / "labels" / f"{t}.parquet") for t in tasks]
    command = ["--stage", "finetune", "--method", method, "--seed", str(seed), "--init", str(init)]
    inputs = ["--demos", *demos, "--labels", *labels]
    inputs += ["--env-state", *env_state] if env_state else []
    run(pamae("train", *common, *command, *inputs, "--out", str(out), "--work-dir", str(work)), out, log)


def privileged(args: argparse.Namespace) -> None:
    results, config = args.results, str(args.config)
    common = ["--config", config, "--scale", args.scale]
    tasks = load_config(args.config, args.scale)["tasks"]
    for split in ("pretrain_demos", "demos"):
        for task in tasks:
            out = results / "env_state" / split / f"{task}.parquet"
            store = results / split / task
            run(
                pamae("env-state", *common, "--demos", str(store), "--out", str(out)),
                out,
                out.with_suffix(".log"),
            )
    env = {
        split: [str(results / "env_state" / split / f"{t}.parquet") for t in tasks]
        for split in ("pretrain_demos", "demos")
    }
    pre = results / "pretrain" / "pi0_privileged"
    pretrain(
        common,
        "pi0_privileged",
        args.base_seed,
        results,
        tasks,
        pre,
        results / "partial" / "pretrain" / "pi0_privileged",
        results / "logs" / "pretrain" / "pi0_privileged.log",
        env["pretrain_demos"],
    )
    for seed in args.seeds:
        for method in PRIVILEGED:
            train = results / "methods" / method / f"seed{seed}" / "train"
            finetune(
                common,
                method,
                seed,
                pre / "model.pt",
                results,
                tasks,
                train,
                results / "partial" / "finetune" / method / f"seed{seed}",
                results / "logs" / "finetune" / method / f"seed{seed}.log",
                env["demos"],
            )
            evaluate_tasks(common, train, method, seed, tasks, results / "logs")


def evaluate_tasks(
    common: list[str], train: Path, method: str, seed: int, tasks: list[str], logs: Path
) -> None:
    """`pamae eval` of one fine-tuned run on every task (the workflow's trial states of `seed`)."""
    for task in tasks:
        out = train.parent / "eval" / f"{task}.parquet"
        run(
            pamae(
                "eval",
                *common,
                "--policy",
                str(train / "model.pt"),
                "--method",
                method,
                "--task",
                task,
                "--seed",
                str(seed),
                "--out",
                str(out),
                "--routing-out",
                str(out.with_suffix(".routing.parquet")),
            ),
            out,
            logs / "eval" / method / f"seed{seed}" / f"{task}.log",
        )


def pi05_study(args: argparse.Namespace) -> None:
    root = args.results / "diagnostics" / "pi05"
    root.mkdir(parents=True, exist_ok=True)
    config = yaml.safe_load(Path(args.config).read_text())
    config["scales"][args.scale]["train"]["pretrain"]["steps"] = args.pretrain_steps
    study_config = root / f"config-{args.pretrain_steps}.yaml"
    study_config.write_text(yaml.safe_dump(config, sort_keys=False))
    common = ["--config", str(study_config), "--scale", args.scale]
    tasks = config["tasks"]
    for backbone in args.backbones:
        pre = root / "pretrain" / backbone
        pretrain(
            common,
            backbone,
            args.base_seed,
            args.results,
            tasks,
            pre,
            root / "partial" / "pretrain" / backbone,
            root / "logs" / "pretrain" / f"{backbone}.log",
        )
        train = root / "methods" / backbone / "seed0" / "train"
        finetune(
            common,
            backbone,
            args.base_seed,
            pre / "model.pt",
            args.results,
            tasks,
            train,
            root / "partial" / "finetune" / backbone,
            root / "logs" / "finetune" / f"{backbone}.log",
        )
        if args.evaluate:
            evaluate_tasks(common, train, backbone, 0, tasks, root / "logs")


def success_table(results: Path) -> pd.DataFrame:
    files = sorted((results / "methods").glob("*/seed*/eval/*.parquet"))
    tables = [pd.read_parquet(f) for f in files if not f.name.endswith(".routing.parquet")]
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame()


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
    study_root = args.results / "diagnostics" / "pi05"
    study = success_table(study_root)
    if not study.empty and not workflow.empty:  # the workflow's pi0 on the same (seed 0) trial states
        study = pd.concat([study, workflow[(workflow["method"] == "pi0") & (workflow["seed"] == 0)]])
    for root, episodes, what in (
        (args.results, workflow, "workflow and privileged runs"),
        (study_root, study, "pi0.5 study"),
    ):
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
    parser.add_argument("study", choices=("privileged", "pi05", "compare", "normalization"))
    parser.add_argument("--results", type=Path, help="a workflow run's results/<scale>")
    parser.add_argument("--checkpoint", type=Path, help="normalization: a pamae checkpoint")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--scale", default="cpu")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="fine-tuning seeds (privileged)")
    parser.add_argument("--base-seed", type=int, default=0, help="the pretraining seed (config `seed`)")
    parser.add_argument("--pretrain-steps", type=int, default=6000, help="pretraining steps (pi05 study)")
    parser.add_argument(
        "--backbones",
        nargs="+",
        default=list(PI05_STUDY),
        choices=PI05_STUDY,
        help="pi05 study: which to run",
    )
    parser.add_argument(
        "--evaluate", action="store_true", help="pi05 study: also evaluate seed 0 on every task"
    )
    args = parser.parse_args()
    needed = "checkpoint" if args.study == "normalization" else "results"
    if getattr(args, needed) is None:
        parser.error(f"{args.study} needs --{needed}")
    study = {"privileged": privileged, "pi05": pi05_study, "compare": compare}.get(args.study, normalization)
    study(args)


if __name__ == "__main__":
    main()
