"""Robot-side features that tasks, data and models share (the ground floor: imports no pamae module).

The sizes of the robot state s_t and action a_t, and the execution descriptor phi_t of PAMAE's
routing feature (paper Sec. III-B):

    phi_t = [g_t, dg_t = g_t - g_{t-1}, ||a_{t-1}^arm||_2, rho_t],   rho_t = min(t / T95, 1)

T95 is the 95th percentile of the training episode lengths; it is stored in the checkpoint so
inference computes phi online from the executed trajectory. Conventions at t = 0:
a_{-1} = 0 and g_{-1} = g_0 (so dg_0 = 0). Actions are the raw 7-D commands in [-1, 1]
(6 arm dimensions, then the gripper command).

The action-norm term is the norm of the 6 arm dimensions of a_{t-1} only. The paper writes
||a_{t-1}||_2 over the whole command, but the gripper command is exactly +-1 in every demo
while a sampled one is continuous: with it, training would see norms >= 1 only and evaluation
would see values below 1 that the router never met. The arm dimensions are continuous in both,
and g_t and dg_t already carry the gripper state. `episode_phi` (offline, training frames) and
`phi_step` (online, one step of the executed trajectory) are the one definition, kept equal by
a test. phi is then standardized with the training-set mean and std inside the model
(vla.VLA.condition), so training and inference share that step as well.
"""

from __future__ import annotations

import numpy as np

STATE_DIM = 11  # eef position (3), eef rotation 6-D (6), the two finger joints (2)
ACTION_DIM = 7  # OSC_POSE delta: 3 position + 3 rotation, then the gripper command
GRIPPER_OPEN = -1.0  # the gripper command a_t[6] that opens the fingers
GRIPPER_CLOSE = 1.0  # and that closes them
NUM_PHASES = 3  # rule-based phase labels y in {0, 1, 2}
# privileged object state (diagnostics only): each task's object poses and task facts, zero-padded
ENV_STATE_DIM = 48
# grounding targets (diagnostics only): where the instruction's object is, then where it goes (m)
GROUNDING_DIM = 6
# pointing targets (diagnostics only): at most this many named things per task, each a position (m)
POINTING_MAX = 6
PHI_DIM = 4
ARM_DIMS = 6  # a_t[:6] arm command, a_t[6] gripper command; ||a_{t-1}|| is over the arm only
GRIPPER_FULL_OPEN = 0.08  # q1 - q2 of the Panda fingers when fully open (m)


def finger_opening(q1: float, q2: float) -> float:
    """g_t = clip((q1 - q2) / 0.08, 0, 1): 1 fully open, 0 closed (paper Sec. III-C).

    The one definition: the env (from its joints) and the policy (from the state) both use it.
    """
    return float(np.clip((float(q1) - float(q2)) / GRIPPER_FULL_OPEN, 0.0, 1.0))


def gripper_opening(state: np.ndarray) -> float:
    """g_t from the state's two finger joints (its last two)."""
    q1, q2 = np.asarray(state, dtype=np.float64)[-2:]
    return finger_opening(q1, q2)


def length_t95(lengths: np.ndarray) -> float:
    """T95 = 95th percentile of training episode lengths (linear interpolation)."""
    lengths = np.asarray(lengths, dtype=np.float64)
    if lengths.size == 0:
        raise ValueError("cannot compute T95 from zero episodes")
    return float(max(np.percentile(lengths, 95), 1.0))


def _phi_rows(t: np.ndarray, g: np.ndarray, g_prev: np.ndarray, a_prev: np.ndarray, t95: float) -> np.ndarray:
    """The one formula for phi, on (N,) t, g, g_{t-1} and (N, 7) a_{t-1}, in float64 -> (N, 4) float32."""
    arm = a_prev[:, :ARM_DIMS]
    norm = np.sqrt((arm * arm).sum(axis=1))
    return np.stack([g, g - g_prev, norm, np.minimum(t / t95, 1.0)], axis=1).astype(np.float32)


def phi_step(t: int, g: float, g_prev: float, a_prev: np.ndarray, t95: float) -> np.ndarray:
    """phi_t for one step: [g_t, g_t - g_{t-1}, ||a_{t-1}[:6]||_2, min(t / T95, 1)]."""

    def one(x: float) -> np.ndarray:
        return np.array([x], dtype=np.float64)

    a_prev = np.asarray(a_prev, dtype=np.float64).reshape(1, -1)
    return _phi_rows(one(t), one(g), one(g_prev), a_prev, t95)[0]


def episode_phi(gripper: np.ndarray, actions: np.ndarray, t95: float) -> np.ndarray:
    """phi_t for every frame of one episode, (T,) g and (T, 7) actions -> (T, 4)."""
    g = np.asarray(gripper, dtype=np.float64)
    a = np.asarray(actions, dtype=np.float64)
    g_prev = np.concatenate([g[:1], g[:-1]])
    a_prev = np.concatenate([np.zeros_like(a[:1]), a[:-1]])
    return _phi_rows(np.arange(len(g), dtype=np.float64), g, g_prev, a_prev, t95)
