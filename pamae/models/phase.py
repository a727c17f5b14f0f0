"""The execution descriptor phi_t of PAMAE's routing feature (paper Sec. III-B).

    phi_t = [g_t, dg_t = g_t - g_{t-1}, ||a_{t-1}||_2, rho_t],   rho_t = min(t / T95, 1)

T95 is the 95th percentile of the training episode lengths; it is stored in the checkpoint so
inference computes phi online from the executed trajectory. Conventions at t = 0:
a_{-1} = 0 and g_{-1} = g_0 (so dg_0 = 0). Actions are the raw 7-D commands in [-1, 1].
"""

from __future__ import annotations

import numpy as np

PHI_DIM = 4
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


def phi_step(t: int, g: float, g_prev: float, a_prev: np.ndarray, t95: float) -> np.ndarray:
    """phi_t for one step: [g_t, g_t - g_{t-1}, ||a_{t-1}||_2, min(t / T95, 1)]."""
    a_prev = np.asarray(a_prev, dtype=np.float64)
    return np.array([g, g - g_prev, np.linalg.norm(a_prev), min(t / t95, 1.0)], dtype=np.float32)


def episode_phi(gripper: np.ndarray, actions: np.ndarray, t95: float) -> np.ndarray:
    """phi_t for every frame of one episode, (T,) g and (T, 7) actions -> (T, 4)."""
    g = np.asarray(gripper, dtype=np.float64)
    a = np.asarray(actions, dtype=np.float64)
    g_prev = np.concatenate([g[:1], g[:-1]])
    a_prev = np.concatenate([np.zeros_like(a[:1]), a[:-1]])
    t = np.arange(len(g), dtype=np.float64)
    return np.stack([g, g - g_prev, np.linalg.norm(a_prev, axis=1), np.minimum(t / t95, 1.0)], axis=1).astype(
        np.float32
    )
