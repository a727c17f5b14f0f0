"""Closed-loop evaluation with stand-in policies (no training needed)."""

import numpy as np
import pytest

from pamae.eval import chunk_rows, evaluate, run_episode
from pamae.models.config import STATE_DIM
from pamae.tasks import get_task, make_env

TASK = "shelf_insert"
THRESHOLDS = {"delta_g": 0.02, "delta_v": 0.003, "delta_c": 0.85}


class ZeroPolicy:
    """Holds still; reports fake routing so the routing log can be checked."""

    needs_images = False
    image_size = 32

    def __init__(self, horizon: int = 4, experts: int = 6):
        self.horizon, self.experts, self.resets = horizon, experts, []

    def reset(self, seed: int = 0) -> None:
        self.resets.append(seed)

    def predict_chunk(self, obs, history):
        assert obs["state"].shape == (STATE_DIM,) and isinstance(obs["instruction"], str)
        weights = np.zeros((3, self.experts), dtype=np.float32)
        weights[:, history["t"] % self.experts] = 1.0
        return np.zeros((self.horizon, 7), dtype=np.float32), {"weights": weights}


class ExpertPolicy:
    """The scripted expert as a one-step-chunk policy: must succeed through the eval loop."""

    needs_images = True
    image_size = 32

    def __init__(self, env):
        self.expert = get_task(TASK).expert_cls(env)

    def reset(self, seed: int = 0) -> None:
        self.expert.reset()

    def predict_chunk(self, obs, history):
        assert obs["agentview"].shape == (32, 32, 3) and obs["wrist"].dtype == np.uint8
        return self.expert.act()[None].astype(np.float32), None


class CrashingPolicy(ZeroPolicy):
    def predict_chunk(self, obs, history):
        if history["t"] >= 8:
            raise RuntimeError("simulated solver blow-up")
        return super().predict_chunk(obs, history)


def test_expert_policy_succeeds_through_the_eval_loop():
    env = make_env(TASK, has_offscreen_renderer=True, camera_size=32)
    log = run_episode(
        env, ExpertPolicy(env), env_seed=3, execute=1, max_steps=get_task(TASK).env_cls.default_horizon
    )
    assert log.success and log.failure == ""
    assert len(log.chunks) == log.steps  # one re-plan per step with E = 1
    rows = chunk_rows(log, {"task": TASK}, THRESHOLDS)
    assert {row["phase"] for row in rows} == {0, 1, 2}
    assert all(row["dominant_expert"] == -1 for row in rows)
    env.close()


def test_zero_policy_times_out_and_logs_every_chunk():
    horizon = 40
    episodes, chunks = evaluate(
        ZeroPolicy(),
        TASK,
        seed=1,
        trials=2,
        eval_seed_start=500,
        execute=3,
        thresholds=THRESHOLDS,
        show_progress=False,
        max_steps=horizon,
    )
    assert episodes["env_seed"].tolist() == [502, 503]  # start + seed * trials + trial
    assert not episodes["success"].any() and (episodes["steps"] == horizon).all()
    assert (episodes["failure"] == "").all()
    per_episode = chunks.groupby("trial")["chunk"].count()
    assert (per_episode == int(np.ceil(horizon / 3))).all()
    first = chunks.iloc[:3]
    assert first["start_step"].tolist() == [0, 3, 6]
    assert first["dominant_expert"].tolist() == [0, 3, 0]  # argmax of the mean weights
    assert set(chunks["phase"]) == {0}  # the gripper never closes


def test_trial_states_are_paired_and_disjoint_from_demo_seeds():
    a, _ = evaluate(ZeroPolicy(), TASK, 0, 2, 1_000_000, 4, THRESHOLDS, show_progress=False, max_steps=4)
    b, _ = evaluate(ZeroPolicy(8), TASK, 0, 2, 1_000_000, 8, THRESHOLDS, show_progress=False, max_steps=8)
    assert a["env_seed"].tolist() == b["env_seed"].tolist() == [1_000_000, 1_000_001]


def test_simulator_failure_is_a_failed_episode_with_its_reason():
    episodes, _ = evaluate(CrashingPolicy(), TASK, 0, 2, 700, 4, THRESHOLDS, show_progress=False)
    assert not episodes["success"].any()
    assert episodes["failure"].str.contains("RuntimeError: simulated solver blow-up").all()
    assert (episodes["steps"] == 8).all()


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="--trials must be positive"):
        evaluate(ZeroPolicy(), TASK, 0, 0, 0, 4, THRESHOLDS)
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        evaluate(ZeroPolicy(), "nope", 0, 1, 0, 4, THRESHOLDS)
