"""Two results trees of the same workflow, file by file: is every output the same? (issue 31's
acceptance: a change that adds checksum metadata must change nothing else.)

    python studies/compare_runs.py BEFORE AFTER [--skip logs benchmarks]

Each file present in both is one of: identical bytes; the same content with other metadata
(Parquet: equal values and schema, only key-value metadata differs, the keys named; JSON and
checkpoints: equal once the differing keys are set aside, their paths named); or different.
Files in only one tree are listed. Logs and job benchmarks (timings) are skipped by default.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq
import torch


def digest(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def nested_differences(a: object, b: object, where: str = "") -> list[str]:
    """Key paths at which two loaded structures (dicts, lists, tensors, values) differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{where}/{k}" for k in sorted(set(a) ^ set(b), key=str)]
        for key in sorted(set(a) & set(b), key=str):
            out += nested_differences(a[key], b[key], f"{where}/{key}")
        return out
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{where} (length)"]
        return [
            d
            for i, (x, y) in enumerate(zip(a, b, strict=True))
            for d in nested_differences(x, y, f"{where}[{i}]")
        ]
    if isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor):
        same = a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
        return [] if same else [where]
    return [] if type(a) is type(b) and a == b else [where]


def compare_file(a: Path, b: Path) -> tuple[str, str]:
    """(verdict, detail): identical, metadata (detail: what differs), or different."""
    if digest(a) == digest(b):
        return "identical", ""
    if a.suffix == ".parquet":
        ta, tb = pq.read_table(a), pq.read_table(b)
        if ta.replace_schema_metadata(None).equals(tb.replace_schema_metadata(None)):
            ma, mb = ta.schema.metadata or {}, tb.schema.metadata or {}
            keys = sorted(k.decode() for k in set(ma) | set(mb) if ma.get(k) != mb.get(k))
            return "metadata", "keys " + ", ".join(keys)
        return "different", "values"
    if a.suffix == ".json":
        paths = nested_differences(json.loads(a.read_text()), json.loads(b.read_text()))
        return ("metadata", ", ".join(paths)) if paths else ("identical", "same content, other bytes")
    if a.suffix == ".pt":
        paths = nested_differences(torch.load(a, weights_only=False), torch.load(b, weights_only=False))
        return ("metadata", ", ".join(paths)) if paths else ("identical", "same content, other bytes")
    return "different", "bytes"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--skip", nargs="*", default=["logs", "benchmarks"], help="folder names to skip")
    args = parser.parse_args()

    def files(root: Path) -> set[Path]:
        return {
            p.relative_to(root)
            for p in root.rglob("*")
            if p.is_file() and not set(p.relative_to(root).parts) & set(args.skip)
        }

    before, after = files(args.before), files(args.after)
    verdicts: Counter[str] = Counter()
    for rel in sorted(before & after):
        verdict, detail = compare_file(args.before / rel, args.after / rel)
        verdicts[verdict] += 1
        if verdict != "identical":
            print(f"{verdict}: {rel} ({detail})")
    for rel in sorted(before - after):
        print(f"only before: {rel}")
    for rel in sorted(after - before):
        print(f"only after: {rel}")
    summary = ", ".join(f"{n} {v}" for v, n in sorted(verdicts.items()))
    print(
        f"{len(before & after)} files in both ({summary}); {len(before - after)} only before, "
        f"{len(after - before)} only after"
    )


if __name__ == "__main__":
    main()
