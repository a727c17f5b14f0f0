"""Physics faults of a MuJoCo step, read from MuJoCo's own diagnostics.

MuJoCo does not raise when a simulation blows up. When qpos, qvel or qacc hold a NaN, an Inf or
a value above mjMAXVAL (1e10), mj_step warns and resets mjData to the model's initial state by
itself; a bad ctrl is warned about and zeroed. The state read after such a step is finite again,
so only the warning counters tell: `mjData.warning[w].number` for each `mujoco.mjtWarning` w.
mj_resetData zeroes them (robosuite's env reset calls it) and MuJoCo's automatic reset then
counts its own warning again, so a fault shows as a counter that differs from its value at the
episode's reset. Every warning counts (bad qpos/qvel/qacc/ctrl, singular inertia, contact or
constraint arena full): after each of them the step is not the model's physics.
"""

from __future__ import annotations

import mujoco
import numpy as np

WARNINGS = tuple(mujoco.mjtWarning(w) for w in range(int(mujoco.mjtWarning.mjNWARNING)))


def mj_data(sim) -> mujoco.MjData:
    """The raw mujoco.MjData under robosuite's MjSim (read it again after a sim is rebuilt)."""
    return sim.data._data


def warning_counts(data: mujoco.MjData) -> np.ndarray:
    """How often each mjtWarning was raised since the last mj_resetData, indexed by mjtWarning."""
    return np.array(data.warning.number, dtype=np.int64)  # one read, not one per warning (6x faster)


def physics_fault(data: mujoco.MjData, counts_at_reset: np.ndarray, action: np.ndarray) -> str | None:
    """What went wrong in the step that `action` drove, or None for a sound step.

    In order: a non-finite action, a MuJoCo warning counter that changed since the episode's
    reset (its name and MuJoCo's text, e.g. "mjWARN_BADQVEL (Nan, Inf or huge value in QVEL at
    DOF 0)"), a non-finite qpos or qvel that MuJoCo let through.
    """
    if not np.all(np.isfinite(action)):
        return f"non-finite action (dims {', '.join(map(str, np.flatnonzero(~np.isfinite(action))))})"
    changed = np.flatnonzero(warning_counts(data) != counts_at_reset)
    if changed.size:
        warning = WARNINGS[changed[0]]
        text = mujoco.mju_warningText(warning, data.warning[warning].lastinfo)
        return f"{warning.name} ({text.split('. ')[0].rstrip('.')})"
    for name in ("qpos", "qvel"):
        if not np.all(np.isfinite(getattr(data, name))):
            return f"non-finite {name}"
    return None
