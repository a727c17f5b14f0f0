"""Data-pipeline throughput: expert collection steps/s (no rendering) and render frames/s.

    python benchmarks/bench_data.py [--tasks drawer_cycle table_cleaning] [--episodes 3] [--size 84]

Prints one line per task; a frame is both cameras (agentview + wrist) at --size px.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from pamae.data.collect import collect
from pamae.data.render import render_store
from pamae.data.store import read_store
from pamae.tasks import TASK_IDS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASK_IDS))
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--size", type=int, default=84)
    args = parser.parse_args()
    print(f"{'task':16s} {'collect steps/s':>16s} {'render frames/s':>16s}  (size {args.size}, 2 cameras)")
    with tempfile.TemporaryDirectory() as tmp:
        for task in args.tasks:
            demos = Path(tmp) / task
            started = time.perf_counter()
            collect(task, args.episodes, seed=0, out=demos, show_progress=False)
            collect_s = time.perf_counter() - started
            steps = len(read_store(demos, columns=["index"]).frames)
            started = time.perf_counter()
            render_store(demos, Path(tmp) / f"{task}-rendered", args.size, show_progress=False)
            render_s = time.perf_counter() - started
            print(f"{task:16s} {steps / collect_s:16.1f} {steps / render_s:16.1f}")


if __name__ == "__main__":
    main()
