"""A dry run of the smoke DAG and the shell commands it would run: what the workflow's rules
wire together, checked without running a job."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def dry_run(tmp_path: Path, *targets: str, override: str = "") -> str:
    """A dry run of the smoke DAG; `override`: YAML merged over config.yaml (--configfile)."""
    command = [sys.executable, "-m", "snakemake", "--snakefile", str(REPO_ROOT / "Snakefile")]
    command += ["--directory", str(tmp_path), "--cores", "1", "-n", "-p", *targets, "--config", "scale=smoke"]
    if override:
        (tmp_path / "override.yaml").write_text(override)
        command += ["--configfile", str(REPO_ROOT / "config.yaml"), str(tmp_path / "override.yaml")]
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    return result.stdout


def shells(out: str, pattern: str) -> list[str]:
    return re.findall(rf"^Shell command: ({pattern}.*)$", out, re.M)
