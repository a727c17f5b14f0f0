"""The smoke-scale Snakemake DAG end to end, in a temporary working directory."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from pamae.data.store import read_store
from pamae.tasks import TASK_IDS

REPO = Path(__file__).resolve().parent.parent


def snakemake(workdir: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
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
        "--config",
        "scale=smoke",
        *args,
    ]
    return subprocess.run(command, cwd=workdir, env=env, capture_output=True, text=True, timeout=1500)


def planned_jobs(dry_run_output: str) -> dict[str, int]:
    """Job counts per rule from the table a dry run prints."""
    return {m[1]: int(m[2]) for m in re.finditer(r"^(\w+)\s+(\d+)$", dry_run_output, re.M) if m[1] != "total"}


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("smoke")
    result = snakemake(workdir, "data")
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return workdir


def test_smoke_data_covers_every_task(smoke_run):
    summary = pd.read_csv(smoke_run / "reports" / "data_summary.csv")
    assert summary["task"].tolist() == list(TASK_IDS)
    assert (summary["scale"] == "smoke").all()
    assert (summary["episodes"] == 2).all()
    assert (summary["episodes_with_all_phases"] == 1.0).all()
    assert summary[["phase0_share", "phase1_share", "phase2_share"]].sum(axis=1).round(6).eq(1.0).all()
    for task in TASK_IDS:
        rendered = read_store(smoke_run / "results" / "smoke" / "rendered" / task)
        assert rendered.has_images and rendered.info["image_size"] == 32
        assert (smoke_run / "results" / "smoke" / "logs" / "collect" / f"{task}.log").is_file()


def test_nothing_reruns_when_nothing_changed(smoke_run):
    result = snakemake(smoke_run, "data", "--dry-run")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "Nothing to be done" in result.stdout + result.stderr


def test_threshold_change_reruns_labels_but_not_collection(smoke_run):
    result = snakemake(
        smoke_run,
        "data",
        "--dry-run",
        "--config",
        "scale=smoke",
        "phase_labels={delta_g: 0.03, delta_v: 0.003, delta_c: 0.85}",
    )
    assert result.returncode == 0, result.stderr[-2000:]
    jobs = planned_jobs(result.stdout)
    assert jobs.get("label") == len(TASK_IDS)
    assert "collect" not in jobs and "render" not in jobs


def test_bad_config_stops_with_the_key_named(tmp_path):
    result = snakemake(tmp_path, "data", "--dry-run", "--config", "scale=smoke", "demo_count=3")
    assert result.returncode != 0
    assert "'demo_count' was unexpected" in result.stdout + result.stderr
