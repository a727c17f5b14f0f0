"""Closed-loop evaluation with stand-in policies (no training needed)."""

import argparse
import gc
import inspect
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import yaml
from _policy_data import tiny_checkpoints

import pamae.evaluation.eval
from pamae.common.config import DEFAULT_CONFIG
from pamae.common.controls import NOISE_STREAM
from pamae.evaluation.engine import (
    PolicyError,
    chunk_rows,
    evaluate,
    make_eval_envs,
    run_episode,
    run_episodes,
)
from pamae.evaluation.eval import add_arguments, run
from pamae.models.model_config import STATE_DIM
from pamae.models.policy import load_policy
from pamae.tasks import get_task, make_env

TASK = "shelf_insert"
THRESHOLDS = {"delta_g": 0.02, "delta_v": 0.003, "delta_c": 0.85}
FULL = 1.0  # task randomization: the full ranges


class StandIn:
    """The batched policy protocol (`new_episode`, `predict_chunks`) over a per-episode `chunk`;
    it stands in for a pi0 checkpoint (`pamae eval --method pi0`)."""

    method = SimpleNamespace(name="pi0")
    needs_env_state = False

    def new_episode(self, seed: int):
        return seed

    def predict_chunks(self, observations, histories, episodes):
        return [self.chunk(m, o, h) for o, h, m in zip(observations, histories, episodes, strict=True)]


class ZeroPolicy(StandIn):
    """Holds still; reports fake routing so the routing log can be checked."""

    needs_images = False
    image_size = 32

    def __init__(self, horizon: int = 4, experts: int = 6):
        self.horizon, self.experts, self.resets = horizon, experts, []

    def new_episode(self, seed: int):
        self.resets.append(seed)
        return seed

    def chunk(self, memory, obs, history):
        assert obs["state"].shape == (STATE_DIM,) and isinstance(obs["instruction"], str)
        weights = np.zeros((3, self.experts), dtype=np.float32)
        weights[:, history["t"] % self.experts] = 1.0
        return np.zeros((self.horizon, 7), dtype=np.float32), {"weights": weights}


class ExpertPolicy(StandIn):
    """The scripted expert as a one-step-chunk policy: must succeed through the eval loop."""

    needs_images = True
    image_size = 32

    def __init__(self, env):
        self.expert = get_task(TASK).expert_cls(env)

    def new_episode(self, seed: int):
        self.expert.reset()

    def chunk(self, memory, obs, history):
        assert obs["agentview"].shape == (32, 32, 3) and obs["wrist"].dtype == np.uint8
        return self.expert.act()[None].astype(np.float32), None


class RandomPolicy(ZeroPolicy):
    """Draws its chunks from a generator of the episode's own, as Policy draws flow noise."""

    def new_episode(self, seed: int):
        super().new_episode(seed)
        return np.random.default_rng(seed)

    def chunk(self, memory, obs, history):
        return memory.uniform(-1.0, 1.0, (self.horizon, 7)).astype(np.float32), None


class CrashingPolicy(ZeroPolicy):
    """A policy bug: its predict call raises at step 8."""

    def chunk(self, memory, obs, history):
        if history["t"] >= 8:
            raise RuntimeError("simulated policy bug")
        return super().chunk(memory, obs, history)


def test_expert_policy_succeeds_through_the_eval_loop():
    env = make_env(TASK, has_offscreen_renderer=True, camera_size=32)
    log = run_episode(
        env, ExpertPolicy(env), env_seed=3, execute=1, max_steps=get_task(TASK).env_cls.default_horizon
    )
    assert log.success and log.failure == ""
    assert log.progress == 1.0  # success is the end of the sub-goal chain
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
        randomization=FULL,
        show_progress=False,
        max_steps=horizon,
    )
    assert episodes["env_seed"].tolist() == [502, 503]  # start + seed * trials + trial
    assert not episodes["success"].any() and (episodes["steps"] == horizon).all()
    assert (episodes["failure"] == "").all()
    # holding still, a trial never gets past the first sub-goal's reaching term: its progress is
    # about the start state's (the arm settles a little under zero actions)
    env = make_env(TASK, randomization=FULL, observations=False)
    for env_seed, progress in zip(episodes["env_seed"], episodes["progress"], strict=True):
        env.reset_episode(int(env_seed))
        start = env.shaped_reward()
        assert 0.0 < progress < 1.0 / (len(env.reward_stages()) + 1)
        assert progress == pytest.approx(start, abs=0.02)
    env.close()
    per_episode = chunks.groupby("trial")["chunk"].count()
    assert (per_episode == int(np.ceil(horizon / 3))).all()
    first = chunks.iloc[:3]
    assert first["start_step"].tolist() == [0, 3, 6]
    assert first["dominant_expert"].tolist() == [0, 3, 0]  # argmax of the mean weights
    assert set(chunks["phase"]) == {0}  # the gripper never closes


def test_trial_states_are_paired_and_disjoint_from_demo_seeds():
    a, _ = evaluate(
        ZeroPolicy(), TASK, 0, 2, 1_000_000, 4, THRESHOLDS, FULL, show_progress=False, max_steps=4
    )
    b, _ = evaluate(
        ZeroPolicy(8), TASK, 0, 2, 1_000_000, 8, THRESHOLDS, FULL, show_progress=False, max_steps=8
    )
    assert a["env_seed"].tolist() == b["env_seed"].tolist() == [1_000_000, 1_000_001]


def test_a_policy_exception_stops_the_job_naming_task_and_trials():
    """Our code raising is a bug, not a failed episode (simulator failures: test_physics_faults)."""
    with pytest.raises(PolicyError) as raised:
        evaluate(CrashingPolicy(), TASK, 0, 2, 700, 4, THRESHOLDS, FULL, show_progress=False, max_steps=12)
    assert str(raised.value) == (
        f"eval {TASK} seed 0: policy raised on trial 0 (env seed 700, step 8), "
        "trial 1 (env seed 701, step 8): RuntimeError: simulated policy bug"
    )
    assert isinstance(raised.value.__cause__, RuntimeError)  # the policy's own traceback follows


class FreezeWatcher(ZeroPolicy):
    """Records how many objects are frozen out of garbage collection at each re-plan."""

    def __init__(self):
        super().__init__()
        self.frozen = []

    def chunk(self, memory, obs, history):
        self.frozen.append(gc.get_freeze_count())
        return super().chunk(memory, obs, history)


def test_the_heap_is_frozen_during_the_job_and_given_back_after():
    policy = FreezeWatcher()
    assert gc.get_freeze_count() == 0
    evaluate(policy, TASK, 0, 2, 700, 4, THRESHOLDS, FULL, show_progress=False, max_steps=8)
    assert policy.frozen and min(policy.frozen) > 0  # the policy and the modules, at least
    assert gc.get_freeze_count() == 0
    with pytest.raises(PolicyError):  # also when the job fails
        evaluate(CrashingPolicy(), TASK, 0, 1, 700, 4, THRESHOLDS, FULL, show_progress=False, max_steps=12)
    assert gc.get_freeze_count() == 0


def test_a_callers_own_freeze_is_kept():
    gc.freeze()
    try:
        frozen = gc.get_freeze_count()
        evaluate(ZeroPolicy(), TASK, 0, 1, 700, 4, THRESHOLDS, FULL, show_progress=False, max_steps=4)
        assert 0 < gc.get_freeze_count() <= frozen  # still frozen, nothing added (some freed)
    finally:
        gc.unfreeze()


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="--trials must be positive"):
        evaluate(ZeroPolicy(), TASK, 0, 0, 0, 4, THRESHOLDS, FULL)
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        evaluate(ZeroPolicy(), "nope", 0, 1, 0, 4, THRESHOLDS, FULL)


@pytest.fixture
def executed(monkeypatch):
    """The actions evaluate() sends to env.step, one list per episode."""
    episodes: list[list[np.ndarray]] = []
    real_make_env = pamae.evaluation.engine.make_env

    def make_env(*args, **kwargs):
        env = real_make_env(*args, **kwargs)
        reset_episode, step = env.reset_episode, env.step
        current: list[list[np.ndarray]] = []  # this env's episode (envs run trials side by side)

        def record_reset(seed):
            episodes.append([])
            current[:] = [episodes[-1]]
            return reset_episode(seed)

        def record_step(action):
            current[0].append(np.array(action))
            return step(action)

        env.reset_episode, env.step = record_reset, record_step
        return env

    monkeypatch.setattr(pamae.evaluation.engine, "make_env", make_env)
    return episodes


def noisy_run(sigma: float | None, trials: int = 2, seed: int = 1, start: int = 500):
    options = {} if sigma is None else {"action_noise": sigma}
    return evaluate(
        RandomPolicy(), TASK, seed, trials, start, 4, THRESHOLDS, FULL, show_progress=False, max_steps=12,
        **options,
    )  # fmt: skip


def test_zero_action_noise_changes_nothing(executed):
    today_episodes, today_chunks = noisy_run(None)
    episodes, chunks = noisy_run(0.0)
    pd.testing.assert_frame_equal(episodes, today_episodes)
    pd.testing.assert_frame_equal(chunks, today_chunks)
    assert episodes.columns.tolist() == [
        "task", "seed", "trial", "env_seed", "success", "steps", "failure", "progress", "action_noise"
    ]  # fmt: skip
    assert (episodes["action_noise"] == 0.0).all()
    for actions, env_seed in zip(executed[2:], episodes["env_seed"], strict=True):
        planned = np.random.default_rng(env_seed).uniform(-1.0, 1.0, (3, 4, 7)).astype(np.float32)
        np.testing.assert_array_equal(np.stack(actions), planned.reshape(12, 7))  # exactly the policy's


def test_action_noise_moves_only_the_arm_and_repeats(executed):
    clean, _ = noisy_run(0.0)
    noisy, _ = noisy_run(0.3)
    noisy_again, _ = noisy_run(0.3)
    assert (noisy["action_noise"] == 0.3).all()
    pd.testing.assert_frame_equal(noisy, noisy_again)
    clean_actions, noisy_actions, again = (np.stack(sum(executed[i : i + 2], [])) for i in (0, 2, 4))
    np.testing.assert_array_equal(noisy_actions, again)
    np.testing.assert_array_equal(noisy_actions[:, 6], clean_actions[:, 6])  # the gripper is untouched
    assert (noisy_actions[:, :6] != clean_actions[:, :6]).all()
    assert np.abs(noisy_actions).max() <= 1.0  # clipped to the action range
    # the noise generator is the trial's own: seeded by its env seed, not by the policy's flow noise
    for trial, env_seed in enumerate(clean["env_seed"]):
        rng = np.random.default_rng([env_seed, NOISE_STREAM])
        arm = clean_actions[12 * trial : 12 * (trial + 1), :6]
        expected = np.clip(arm + np.stack([rng.normal(0.0, 0.3, 6) for _ in range(12)]), -1.0, 1.0)
        np.testing.assert_allclose(noisy_actions[12 * trial : 12 * (trial + 1), :6], expected)


def test_a_trials_action_noise_does_not_depend_on_its_position(executed):
    noisy_run(0.3, trials=2, seed=1, start=500)  # env seeds 502, 503
    alone, _ = noisy_run(0.3, trials=1, seed=0, start=503)
    assert alone["env_seed"].tolist() == [503]
    np.testing.assert_array_equal(np.stack(executed[2]), np.stack(executed[1]))


def test_negative_action_noise_is_named():
    with pytest.raises(ValueError, match="--action-noise must be >= 0"):
        evaluate(ZeroPolicy(), TASK, 0, 1, 0, 4, THRESHOLDS, FULL, action_noise=-0.1)


EVAL_ARGS = (
    f"--scale smoke --policy model.pt --method pi0_noisy --task {TASK} --seed 0 --trials 1 --execute 4"
    " --eval-seed-start 900 --delta-g 0.02 --delta-v 0.003 --delta-c 0.85"
    " --out e.parquet --routing-out r.parquet"
)


def parse(*extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args([*EVAL_ARGS.split(), *extra])


def test_noise_and_forced_experts_arguments():
    args = parse()
    assert args.action_noise is None and args.force_experts is None  # None: the config's
    args = parse("--action-noise", "0.3", "--force-experts", "2,3,0")
    assert args.action_noise == 0.3 and args.force_experts == [2, 3, 0]
    for bad in ("2,x", "1,-1"):
        with pytest.raises(SystemExit):
            parse("--force-experts", bad)


@pytest.mark.parametrize("forced", [None, "2,3,0"])
def test_eval_command_records_noise_and_forced_experts(tmp_path, monkeypatch, forced):
    import pamae.models.policy

    assert "force_experts" in inspect.signature(pamae.models.policy.load_policy).parameters  # the real API
    loaded = []
    monkeypatch.setattr(
        pamae.models.policy, "load_policy", lambda path, **kw: loaded.append(kw) or ZeroPolicy()
    )
    (tmp_path / "model.pt").write_bytes(b"")
    args = parse("--action-noise", "0.3", *(["--force-experts", forced] if forced else []))
    args.policy, args.out, args.routing_out = (
        tmp_path / name for name in ("model.pt", "e.parquet", "r.parquet")
    )
    args.max_steps = 4
    run(args)
    assert loaded == [
        {"force_experts": None if forced is None else [2, 3, 0], "device": "auto", "precision": "auto"}
    ]
    episodes = pd.read_parquet(args.out)
    assert episodes["method"].tolist() == ["pi0_noisy"] and episodes["action_noise"].tolist() == [0.3]
    assert episodes["forced_experts"].tolist() == [forced or ""]


def evaluated_with(tmp_path, monkeypatch, *extra: str) -> tuple[dict, pd.DataFrame]:
    """`pamae eval` of a stand-in policy with EVAL_ARGS (less its settings) and `extra`: the
    arguments evaluate() received and the episodes table written."""
    import pamae.models.policy

    monkeypatch.setattr(pamae.models.policy, "load_policy", lambda path, **kw: ZeroPolicy())
    received = {}

    def spy(*args, **kwargs):  # the module's own evaluate, with a short time limit
        received.update(inspect.signature(evaluate).bind(*args, **kwargs).arguments)
        return evaluate(*args, **{**kwargs, "max_steps": 4})

    monkeypatch.setattr(pamae.evaluation.eval, "evaluate", spy)
    (tmp_path / "model.pt").write_bytes(b"")
    argv = [f"--policy={tmp_path / 'model.pt'}", "--task", TASK, "--seed", "0", "--method", "pi0_noisy"]
    argv += ["--out", str(tmp_path / "e.parquet"), "--routing-out", str(tmp_path / "r.parquet"), *extra]
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    run(parser.parse_args(argv))
    return received, pd.read_parquet(tmp_path / "e.parquet")


def test_eval_reads_its_settings_from_the_config_and_a_flag_overrides_one(tmp_path, monkeypatch):
    config = yaml.safe_load(DEFAULT_CONFIG.read_text())
    config["scales"]["smoke"]["eval"].update(trials=3, execute=5, batch=2)
    config["phase_labels"]["delta_g"] = 0.05
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    received, episodes = evaluated_with(tmp_path, monkeypatch, "--config", str(path), "--scale", "smoke")
    assert received["trials"] == 3 and received["execute"] == 5 and received["batch"] == 2
    assert received["eval_seed_start"] == config["eval_seed_start"] and received["max_steps"] == 48
    assert received["randomization"] == 1.0  # the schema's default: smoke sets none
    assert received["thresholds"] == {"delta_g": 0.05, "delta_v": 0.003, "delta_c": 0.85}
    noise = config["methods"]["pi0_noisy"]["action_noise"]
    assert received["action_noise"] == noise and episodes["action_noise"].tolist() == [noise] * 3
    argv = ["--config", str(path), "--scale", "smoke", "--trials", "2", "--action-noise", "0", "--overwrite"]
    received, episodes = evaluated_with(tmp_path, monkeypatch, *argv, "--force-experts", "0,1,2")
    assert received["trials"] == 2 and received["execute"] == 5 and received["action_noise"] == 0.0
    assert len(episodes) == 2


@pytest.fixture(scope="module")
def tiny_policies(tmp_path_factory):
    """Checkpoints of three method kinds with tiny, briefly trained weights (32 px images)."""
    return tiny_checkpoints(tmp_path_factory.mktemp("eval_policies"), ("pamae_pi0", "progressvla"))


@pytest.mark.parametrize("method", ["pi0", "pamae_pi0", "progressvla"])
def test_batched_trials_equal_trials_run_one_at_a_time(tiny_policies, method):
    """Lockstep batches (one policy call per re-plan) give the tables of sequential trials."""
    policy = load_policy(tiny_policies[method])
    run_ = {
        batch: evaluate(
            policy,
            TASK,
            1,
            5,
            800,
            3,
            THRESHOLDS,
            FULL,
            show_progress=False,
            max_steps=10,
            action_noise=0.05,
            batch=batch,
        )  # fmt: skip
        for batch in (1, 2, 5)
    }
    episodes, chunks = run_[1]
    assert len(episodes) == 5 and (episodes["failure"] == "").all() and (episodes["steps"] == 10).all()
    assert len(chunks) == 5 * 4  # ceil(10 / 3) re-plans per trial
    if method == "pamae_pi0":
        assert chunks["weights"].map(len).eq(len(policy.model.action.experts)).all()
    for batch in (2, 5):
        assert run_[batch][0].equals(episodes), batch
        assert run_[batch][1].equals(chunks), batch


class BadActionForOneTrial(RandomPolicy):
    """Sends 6-D actions to the trial seeded 901: its env step raises, the others run on."""

    def chunk(self, memory, obs, history):
        actions, routing = super().chunk(memory, obs, history)
        return (actions[:, :6] if memory.bit_generator.seed_seq.entropy == 901 else actions), routing


def test_a_failing_trial_does_not_stop_its_batch():
    episodes, _ = evaluate(
        BadActionForOneTrial(), TASK, 0, 3, 900, 4, THRESHOLDS, FULL, show_progress=False, max_steps=8
    )
    failed = episodes.set_index("env_seed")["failure"]
    assert failed[901].startswith("simulator: ValueError: ") and "expected a 7-D action, got 6" in failed[901]
    assert (failed.drop(901) == "").all()
    assert episodes.set_index("env_seed").loc[[900, 902], "steps"].tolist() == [8, 8]


class SeeingPolicy(StandIn):
    """Random chunks; at each re-plan it checks that the images evaluation gave it are bitwise
    robosuite's images of the state of the env that runs the trial (`env_of`, filled by the
    engine's step hook)."""

    needs_images = True
    image_size = 32

    def __init__(self):
        self.env_of, self.checked = {}, 0

    def new_episode(self, seed: int):
        return seed, np.random.default_rng(seed)

    def chunk(self, memory, obs, history):
        seed, rng = memory
        reference = self.env_of[seed].robosuite_camera_images()
        np.testing.assert_array_equal(obs["agentview"], reference["agentview"])
        np.testing.assert_array_equal(obs["wrist"], reference["robot0_eye_in_hand"])
        self.checked += 1
        return rng.uniform(-1.0, 1.0, (3, 7)).astype(np.float32), None


def test_evaluation_sees_robosuites_images_at_any_batch_size():
    """Evaluation draws through the shared renderer: in a batch, each trial's images are those of
    its own env's state, bitwise robosuite's, and the trials do not depend on the batch."""
    seeds = [910, 911, 912]
    owner = make_env(TASK, has_offscreen_renderer=True, camera_size=32, observations=False)
    eef = {}
    for batch in (1, 3):
        policy = SeeingPolicy()
        envs = make_eval_envs(TASK, batch, policy, FULL)
        assert all(env.sim._render_context_offscreen is None for env in envs)  # no robosuite renderer
        for env in envs:
            env.borrow_renderer(owner)  # robosuite's reference images, for the check only

        def seen(index, env, policy=policy):
            policy.env_of[seeds[index]] = env

        logs = run_episodes(envs, policy, seeds, 3, 9, on_step=seen)
        assert policy.checked == 3 * 3 and [log.failure for log in logs] == [""] * 3
        eef[batch] = np.stack([np.stack(log.eef_pos) for log in logs])
    np.testing.assert_array_equal(eef[3], eef[1])
