"""Phase labels on hand-made gripper / end-effector sequences (paper Sec. III-C)."""

import numpy as np
import pytest

from pamae.data.labels import expert_agreement, label_store, phase_labels

THRESHOLDS = {"delta_g": 0.02, "delta_v": 0.003, "delta_c": 0.85}


def still(n: int, at=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.tile(np.asarray(at, dtype=float), (n, 1))


def test_single_grasp_gives_0_then_1_then_2():
    # open for 3 steps, close over 2 steps, hold still 2 steps, then move 1 cm/step closed
    g = np.array([1.0, 1.0, 1.0, 0.7, 0.5, 0.5, 0.5, 0.5, 0.5])
    p = np.vstack([still(7), [[0.01, 0, 0], [0.02, 0, 0]]])
    labels = phase_labels(g, p, **THRESHOLDS)
    # t_c = 3 (first dg < -0.02), t_m = 7 (first step after t_c moving > 3 mm with g < 0.85)
    assert labels.tolist() == [0, 0, 0, 1, 1, 1, 1, 2, 2]


def test_motion_before_closing_is_not_transport():
    g = np.array([1.0, 1.0, 1.0, 0.6, 0.6])
    p = np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [0.02, 0, 0], [0.02, 0, 0]])
    assert phase_labels(g, p, **THRESHOLDS).tolist() == [0, 0, 0, 1, 1]


def test_moving_with_open_gripper_after_contact_stays_contact():
    # closing starts but the gripper stays above delta_c while moving: still phase 1
    g = np.array([1.0, 0.95, 0.9, 0.9])
    p = np.array([[0, 0, 0], [0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]])
    assert phase_labels(g, p, **THRESHOLDS).tolist() == [0, 1, 1, 1]


def test_slow_gripper_drift_is_not_contact():
    g = np.linspace(1.0, 0.9, 20)  # 0.005 per step, below delta_g
    assert set(phase_labels(g, still(20), **THRESHOLDS).tolist()) == {0}


def test_rule_restarts_after_release_when_another_grasp_follows():
    g = np.array([1, 0.5, 0.5, 0.5, 1.0, 1.0, 0.5, 0.5, 0.5, 1.0, 1.0])
    moves = [0, 0, 0, 0.01, 0.01, 0.01, 0.01, 0.01, 0.02, 0.02, 0.02]
    p = np.column_stack([np.cumsum(moves), np.zeros(11), np.zeros(11)])
    labels = phase_labels(g, p, **THRESHOLDS).tolist()
    # grasp 1: contact at 1, transport at 3; re-open at 4 restarts (another grasp follows at 6);
    # grasp 2: contact at 6, transport at 7; the final release at 9 keeps phase 2
    assert labels == [0, 1, 1, 2, 0, 0, 1, 2, 2, 2, 2]


def test_shape_errors_name_the_shapes():
    with pytest.raises(ValueError, match=r"\(4, 2\)"):
        phase_labels(np.ones(4), np.zeros((4, 2)), **THRESHOLDS)


def test_label_store_keys_and_agreement():
    import pandas as pd

    frames = pd.DataFrame(
        {
            "episode_index": [0, 0, 0, 1, 1],
            "frame_index": [0, 1, 2, 0, 1],
            "observation.gripper": [1.0, 0.5, 0.5, 1.0, 1.0],
            "observation.eef_pos": [
                np.zeros(3),
                np.zeros(3),
                np.array([0.01, 0, 0]),
                np.zeros(3),
                np.zeros(3),
            ],
            "expert_stage": [0, 1, 2, 0, 0],
        }
    )
    labels = label_store(frames, **THRESHOLDS)
    assert labels[["episode_index", "frame_index"]].values.tolist() == [
        [0, 0],
        [0, 1],
        [0, 2],
        [1, 0],
        [1, 1],
    ]
    assert labels["phase"].tolist() == [0, 1, 2, 0, 0]
    assert expert_agreement(labels, (0, 1, 2)) == 1.0
    assert expert_agreement(labels, (0, 0, 0)) == pytest.approx(3 / 5)
