"""The heap alive at a job's start kept out of garbage collection while the job's loop runs.

robosuite's `MjSim.free` runs a full `gc.collect()` for every sim it frees: at each env close
and at each `reset_from_xml_string` (a replayed or re-rendered episode). A full collection walks
every tracked object (torch, robosuite, a policy); `gc.freeze` moves the ones alive at the
start to a generation that collections skip.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def frozen_heap() -> Iterator[None]:
    """Keep the objects alive at the start (torch, robosuite, the policy) out of garbage collection
    while the block runs (`gc.freeze`), and give them back to it afterwards.

    Why: a full collection walks every tracked object, about 0.25 s with a policy loaded, and
    robosuite's `MjSim.free` runs one per freed sim on top of the automatic ones: 3 s of a
    30 s, 20-trial evaluation job (docs/measurements.md). Objects made inside the block are
    collected as usual; nothing a job computes depends on when a collection runs. A caller that froze
    the heap itself keeps its freeze (`gc.unfreeze` would undo it): then this does nothing.
    """
    if gc.get_freeze_count():
        yield
        return
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
