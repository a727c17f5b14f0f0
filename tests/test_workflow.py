"""The smoke-scale Snakemake DAG end to end, in a temporary working directory.

Every rule runs: collect -> render -> label -> pretrain -> fine-tune -> evaluate -> report,
figures and notebooks. Then the DAG is asked what a change would rerun, on that run and on a
"touched" one (every output made empty and recorded as done by `snakemake --touch`: the same
records a finished run leaves, in seconds).
"""

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import nbformat
import pandas as pd
import pytest
from nbclient import NotebookClient

from pamae.data.store import read_store
from pamae.tasks import TASK_IDS

REPO = Path(__file__).resolve().parent.parent
REPORT_FILES = (
    "table1.csv",
    "table2.csv",
    "routing.csv",
    "success.csv",
    "averages.csv",
    "claims.csv",
    "comparison.md",
    "params.csv",
    "data_summary.csv",
    "competence.csv",
    "competence_growth.csv",
)
FIGURES = (
    *("tasks.png", "success.png", "expert_usage.png", "training_curves.png", "validation_curves.png"),
    "competence.png",
)


def override(workdir: Path, name: str, text: str) -> str:
    """A config file merged over config.yaml, as a user editing one block would make."""
    path = workdir.parent / f"override-{name}.yaml"
    path.write_text(text)
    return str(path)


def fresh_shell_path() -> str:
    """PATH without the venv's bin: the shell of a user who never activated the venv."""
    venv_bin = str(Path(sys.executable).parent)
    return os.pathsep.join(p for p in os.environ["PATH"].split(os.pathsep) if p and p != venv_bin)


def snakemake(workdir: Path, *args: str, config: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    # `.venv/bin/snakemake ...` from a fresh shell: the jobs must find `pamae` without PATH's help
    env = dict(os.environ, PATH=fresh_shell_path())
    command = [
        sys.executable,
        "-m",
        "snakemake",
        "--snakefile",
        str(REPO / "Snakefile"),
        "--directory",
        str(workdir),
        "--cores",
        "2",
        *args,
        "--config",
        "scale=smoke",
        *config,
    ]
    # one smoke DAG takes about 10 min alone on 2 cores; the limit leaves room for a loaded machine
    return subprocess.run(command, cwd=workdir, env=env, capture_output=True, text=True, timeout=3600)


def planned_jobs(dry_run_output: str) -> dict[str, int]:
    """Job counts per rule from the table a dry run prints."""
    return {m[1]: int(m[2]) for m in re.finditer(r"^(\w+)\s+(\d+)$", dry_run_output, re.M) if m[1] != "total"}


def reports_of(workdir: Path) -> Path:
    """Where a smoke run's tables go: beside its results, never the published reports/."""
    return workdir / "results" / "smoke" / "reports"


def numbers(workdir: Path) -> dict[str, pd.DataFrame]:
    return {
        name: pd.read_csv(reports_of(workdir) / name) for name in ("table1.csv", "success.csv", "routing.csv")
    }


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("smoke")
    result = snakemake(workdir, "all")
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return workdir


def test_smoke_data_covers_every_task(smoke_run):
    summary = pd.read_csv(reports_of(smoke_run) / "data_summary.csv")
    assert summary["task"].tolist() == list(TASK_IDS)
    assert (summary["scale"] == "smoke").all()
    assert (summary["episodes"] == 2).all()
    assert (summary["episodes_with_all_phases"] == 1.0).all()
    shares = summary[["phase0_share", "phase1_share", "phase2_share"]].sum(axis=1)
    assert ((shares - 1.0).abs() < 1e-3).all()  # the CSV keeps 4 decimals
    for task in TASK_IDS:
        for split in ("rendered", "pretrain_rendered"):  # fine-tuning demos, and the pretraining split
            rendered = read_store(smoke_run / "results" / "smoke" / split / task)
            assert rendered.has_images and rendered.info["image_size"] == 32
        assert (smoke_run / "results" / "smoke" / "logs" / "collect" / "demos" / f"{task}.log").is_file()
    pretrain_seeds = read_store(smoke_run / "results" / "smoke" / "pretrain_demos" / "drawer_cycle").episodes
    assert pretrain_seeds["seed"].min() >= 500000  # disjoint from the fine-tuning demos (seeds 0..)


def test_validation_loss_is_reported_for_every_trained_method(smoke_run):
    validation = pd.read_csv(reports_of(smoke_run) / "validation.csv")
    assert list(validation.columns[:5]) == ["method", "task", "val_fm", "ci_low", "ci_high"]
    assert "pi0_noisy" not in set(validation["method"])  # a control is not trained
    assert len(set(validation["method"])) == 9 and set(validation["task"]) == {*TASK_IDS, "all"}
    assert (validation["val_fm"] > 0).all()
    assert (validation["ci_low"] <= validation["val_fm"] * (1 + 1e-9)).all()  # up to float rounding


def test_smoke_reports_have_the_papers_shape(smoke_run):
    reports = reports_of(smoke_run)
    for name in REPORT_FILES:
        assert (reports / name).is_file(), name
    for name in FIGURES:
        assert (reports / "figures" / name).stat().st_size > 1000, name
    table1 = pd.read_csv(reports / "table1.csv")
    assert table1.columns.tolist() == ["Method", "kind", "T.C.", "D.C.", "L.O.", "S.I.", "C.U.", "Avg."]
    assert table1["kind"].tolist() == ["method"] * 6 + ["reference"] * 2  # the expert, the blind replay
    assert table1.iloc[:, 2:].notna().all().all()
    assert table1.iloc[:, 2:].apply(lambda c: c.between(0, 100)).all().all()
    table2 = pd.read_csv(reports / "table2.csv")
    assert table2.columns.tolist() == ["Task", "Base", "-S1", "-R", "-P", "Full"] and len(table2) == 6
    routing = pd.read_csv(reports / "routing.csv")
    assert set(routing["method"]) == {
        "pamae_pi0",
        "pamae_pi05",
        "pamae_pi0_no_s1",
        "pamae_pi0_no_route",
        "pamae_pi0_no_phase",
    }
    assert routing["PCP"].between(100 / 6, 100).all()
    assert (smoke_run / "results" / "smoke" / "methods" / "pamae_pi0" / "summary.csv").is_file()
    # the ladder: a quarter, a half, all and four times the smoke scale's 20 fine-tuning steps
    competence = pd.read_csv(reports / "competence.csv")
    assert competence["level"].tolist() == [5, 10, 20, 80]  # 0.25, 0.5, 1 and 4 x the 20 steps
    assert competence[["pi0_success", "pamae_success"]].apply(lambda c: c.between(0, 100)).all().all()
    assert pd.read_csv(reports / "competence_growth.csv")["lower"].tolist() == [5, 10, 20]


def test_smoke_run_leaves_the_published_reports_alone(smoke_run):
    """reports/ holds the published (cpu) scale; a smoke run writes nothing there."""
    assert not (smoke_run / "reports").exists()
    assert (reports_of(smoke_run) / "table1.csv").is_file()


def test_smoke_jobs_ran_from_a_shell_without_the_venv_on_path(smoke_run):
    # every job of the smoke run found `pamae` though the PATH it was started with has none
    assert shutil.which("pamae", path=fresh_shell_path()) is None


def test_snakemake_report_holds_the_tables_and_figures(smoke_run):
    archive = smoke_run / "report.zip"
    result = snakemake(smoke_run, "all", "--report", str(archive))
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    names = {Path(name).name for name in zipfile.ZipFile(archive).namelist()}
    expected = {"table1.csv", "table2.csv", "claims.csv", "validation.csv", *FIGURES}
    assert expected <= names, sorted(expected - names)


@pytest.mark.parametrize("name", ["results.ipynb", "routing.ipynb"])
def test_notebooks_execute_on_smoke_outputs(smoke_run, name, monkeypatch):
    monkeypatch.setenv("PAMAE_ROOT", str(smoke_run))
    monkeypatch.setenv("PAMAE_SCALE", "smoke")
    notebook = nbformat.read(REPO / "notebooks" / name, as_version=4)
    NotebookClient(
        notebook, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(smoke_run)}}
    ).execute()
    errors = [o for c in notebook.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors


def test_nothing_reruns_when_nothing_changed(smoke_run):
    result = snakemake(smoke_run, "all", "--dry-run")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "Nothing to be done" in result.stdout + result.stderr


def test_threshold_change_reruns_labels_but_not_collection(smoke_run):
    changed = override(smoke_run, "labels", "phase_labels: {delta_g: 0.03, delta_v: 0.003, delta_c: 0.85}\n")
    resolved = smoke_run / "results" / "smoke" / "config.yaml"  # what every job reads (--config)
    before = resolved.read_text()
    result = snakemake(smoke_run, "all", "--dry-run", "--configfile", changed)
    assert result.returncode == 0, result.stderr[-2000:]
    assert resolved.read_text() == before, "a dry run rewrote the configuration that jobs read"
    jobs = planned_jobs(result.stdout)
    assert jobs.get("label") == len(TASK_IDS) and jobs.get("finetune") == 9
    assert "collect" not in jobs and "render" not in jobs and "pretrain" not in jobs


def test_one_method_change_reruns_only_that_method(smoke_run):
    changed = override(smoke_run, "method", "methods: {pamae_pi0_no_route: {lambda_smooth: 0.2}}\n")
    result = snakemake(smoke_run, "all", "--dry-run", "--configfile", changed)
    assert result.returncode == 0, result.stderr[-2000:]
    jobs = planned_jobs(result.stdout)
    assert jobs.get("finetune") == 1 and jobs.get("evaluate") == len(TASK_IDS)
    assert "pretrain" not in jobs and "collect" not in jobs


def test_bad_config_stops_with_the_key_named(tmp_path):
    result = snakemake(tmp_path, "data", "--dry-run", config=("demo_count=3",))
    assert result.returncode != 0
    assert "'demo_count' was unexpected" in result.stdout + result.stderr


def test_new_seed_changes_the_numbers(smoke_run):
    before = numbers(smoke_run)
    tables = str(reports_of(smoke_run).relative_to(smoke_run) / "table1.csv")  # not videos and figures
    result = snakemake(smoke_run, tables, config=("seed=1",))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    after = numbers(smoke_run)
    assert after["table1.csv"].shape == before["table1.csv"].shape
    changed = [name for name in before if not before[name].equals(after[name])]
    assert changed, "no report number changed with the seed"
    assert planned_jobs(snakemake(smoke_run, tables, "--dry-run", config=("seed=1",)).stdout) == {}


@pytest.fixture(scope="module")
def touched_run(tmp_path_factory):
    """A smoke workflow that Snakemake's records call complete: every output of `all` created
    empty, then `--touch --forceall` (which records each job's params as a run would)."""
    workdir = tmp_path_factory.mktemp("touched")
    summary = snakemake(workdir, "all", "--summary")
    assert summary.returncode == 0, summary.stderr[-2000:]
    for line in summary.stdout.splitlines()[1:]:
        path = workdir / line.split("\t")[0]
        if path.suffix:  # a file output; the outputs without a suffix are directories
            path.parent.mkdir(parents=True, exist_ok=True)
            path.touch()
        else:
            path.mkdir(parents=True, exist_ok=True)
    touched = snakemake(workdir, "all", "--touch", "--forceall")
    assert touched.returncode == 0, touched.stderr[-2000:]
    return workdir


def params_changed(dry_run_output: str) -> set[str]:
    """The rules of the jobs a dry run gives "Params have changed" as their reason (a job whose
    inputs change too gives that reason instead)."""
    rules = re.findall(r"^rule (\w+):\n(?:    .*\n)*?    reason: Params have changed", dry_run_output, re.M)
    return set(rules)


AFTER_TRAINING = {"evaluate", "method_summary", "report", "figures", "video"}
# the competence ladder (in `all`): pi0 and PAMAE(pi0) fine-tuned and evaluated at lower budgets
LADDER = {"ladder_finetune", "ladder_evaluate", "competence_table"}
# a change to one stage's settings -> the rules whose params change (those that read it) and
# every rule that would rerun (those, and the ones after them); the ones before them never do
STAGE_CHANGES = {
    # the layouts are rendered at the image size too
    "render": (
        "scales: {smoke: {data: {image_size: 48}}}",
        {"render", "layouts"},
        {"render", "layouts", "pretrain", "finetune", "validation_report", *AFTER_TRAINING, *LADDER},
    ),
    # the fine-tuning split's layouts: only what fine-tunes on them, never pretraining
    "layouts": (
        "scales: {smoke: {data: {layouts: {count: 5}}}}",
        {"layouts"},
        {"layouts", "finetune", "validation_report", *AFTER_TRAINING, *LADDER},
    ),
    "label": (
        "phase_labels: {delta_g: 0.03}",
        {"label"},
        {"label", "data_summary", "contact_sheet", "finetune", "validation_report", *AFTER_TRAINING, *LADDER},
    ),
    "pretrain": (
        "scales: {smoke: {train: {pretrain: {lr: 2.0e-3}}}}",
        {"pretrain"},
        {"pretrain", "finetune", "validation_report", *AFTER_TRAINING, *LADDER},
    ),
    "finetune": (
        "scales: {smoke: {train: {finetune: {lr: 2.0e-3}}}}",
        {"finetune", "ladder_finetune"},
        {"finetune", "validation_report", *AFTER_TRAINING, *LADDER},
    ),
    # an override puts its method first in `methods:` (Snakemake merges config.yaml into it),
    # and params.csv lists the methods in that order: params_table reruns, as it should
    "method": (
        "methods: {pamae_pi0_no_route: {lambda_smooth: 0.2}}",
        {"finetune", "params_table"},
        {"finetune", "validation_report", "evaluate", "method_summary", "report", "figures", "params_table"},
    ),
    # Table I's reference rows run on the same trial states
    "evaluate": (
        "scales: {smoke: {eval: {trials: 2}}}",
        {"evaluate", "reference", "ladder_evaluate"},
        {*AFTER_TRAINING, "reference", "ladder_evaluate", "competence_table"},
    ),
    "control": (
        "methods: {pi0_noisy: {action_noise: 0.1}}",
        {"evaluate", "params_table"},
        {"evaluate", "method_summary", "report", "figures", "params_table"},
    ),
    "report": (
        "report: {table1: {pi0: pi-zero}}",
        {"report", "competence_table"},
        {"report", "figures", "competence_table"},
    ),
    "video": ("videos: {fps: 10}", {"video"}, {"video"}),
}


@pytest.mark.parametrize("stage", list(STAGE_CHANGES))
def test_a_setting_reruns_only_the_jobs_that_read_it(touched_run, stage):
    """The issue's probe: a fine-tuning lr reran pretraining, whose params held the train block."""
    workdir = touched_run
    text, readers, reruns = STAGE_CHANGES[stage]
    changed = override(workdir, stage, text + "\n")
    result = snakemake(workdir, "all", "--dry-run", "--configfile", changed)
    assert result.returncode == 0, result.stderr[-2000:]
    assert params_changed(result.stdout) == readers
    assert set(planned_jobs(result.stdout)) - {"all"} == reruns
