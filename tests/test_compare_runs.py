"""studies/compare_runs.py tells identical outputs, outputs that differ only in metadata, and
outputs that differ, file by file."""

import json
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import torch

REPO = Path(__file__).resolve().parents[1]


def write_tree(root: Path, value: float, metadata: bytes, digests: str) -> None:
    (root / "logs").mkdir(parents=True)
    (root / "logs" / "job.log").write_text(f"took {value} s")  # timings: skipped
    table = pa.table({"x": [1.0, value]}).replace_schema_metadata({b"pamae.content_sha256": metadata})
    pq.write_table(table, root / "eval.parquet")
    pq.write_table(pa.table({"y": [1, 2]}), root / "same.parquet")
    (root / "info.json").write_text(json.dumps({"frames": 3, "pamae_files": {"a": digests}}))
    torch.save({"model": {"w": torch.ones(2)}, "digests": digests}, root / "model.pt")
    (root / "table.csv").write_text(f"x\n{value}\n")


def compare(before: Path, after: Path) -> str:
    command = [sys.executable, str(REPO / "studies" / "compare_runs.py"), str(before), str(after)]
    return subprocess.run(command, capture_output=True, text=True, check=True).stdout


def test_metadata_only_differences_are_told_from_real_ones(tmp_path):
    write_tree(tmp_path / "a", 2.0, b"aaa", "d1")
    write_tree(tmp_path / "b", 2.0, b"bbb", "d2")
    out = compare(tmp_path / "a", tmp_path / "b")
    assert "metadata: eval.parquet (keys pamae.content_sha256)" in out
    assert "metadata: info.json (/pamae_files/a)" in out and "metadata: model.pt (/digests)" in out
    assert "5 files in both (2 identical, 3 metadata); 0 only before, 0 only after" in out
    write_tree(tmp_path / "c", 3.0, b"aaa", "d1")
    (tmp_path / "c" / "extra.csv").write_text("z")
    out = compare(tmp_path / "a", tmp_path / "c")
    assert "different: eval.parquet (values)" in out and "different: table.csv (bytes)" in out
    assert "only after: extra.csv" in out and "logs" not in out
