"""Real physics faults end an episode as a recorded failure; a policy's exception stops the job."""

import mujoco
import numpy as np
import pytest
from test_eval import FULL, TASK, THRESHOLDS, CrashingPolicy, ZeroPolicy, parse

import pamae.evaluation.eval
from pamae.evaluation.engine import PolicyError, evaluate
from pamae.tasks.physics import physics_fault, warning_counts

ARM = """<mujoco><worldbody><body><joint name="j" type="hinge"/><geom size=".1" mass="1"/></body>
</worldbody><actuator><motor joint="j"/></actuator></mujoco>"""


@pytest.fixture(autouse=True)
def mujoco_log_in_tmp(tmp_path, monkeypatch):
    """MuJoCo appends every warning to MUJOCO_LOG.TXT in the working directory."""
    monkeypatch.chdir(tmp_path)


def test_mujoco_resets_a_blow_up_itself_and_only_its_warning_counter_tells():
    model = mujoco.MjModel.from_xml_string(ARM)
    data = mujoco.MjData(model)
    at_reset = warning_counts(data)
    assert physics_fault(data, at_reset, np.zeros(1)) is None
    data.qvel[:] = 1e12  # above mjMAXVAL: mj_step warns and resets mjData
    mujoco.mj_step(model, data)
    assert np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()
    assert (
        physics_fault(data, at_reset, np.zeros(1))
        == "mjWARN_BADQVEL (Nan, Inf or huge value in QVEL at DOF 0)"
    )
    mujoco.mj_resetData(model, data)  # what robosuite's env reset calls: the counters start over
    assert (warning_counts(data) == 0).all()
    data.ctrl[:] = np.nan
    mujoco.mj_step(model, data)
    assert physics_fault(data, at_reset, np.zeros(1)).startswith("mjWARN_BADCTRL ")
    # counted against the episode's start, not against zero
    assert physics_fault(data, warning_counts(data), np.zeros(1)) is None
    assert physics_fault(data, warning_counts(data), np.array([0.0, np.inf])) == "non-finite action (dims 1)"


@pytest.fixture
def faults(monkeypatch):
    """Faults to inject into the envs evaluate() builds: {env seed: (step, what)}, where what is
    "reset" (the reset raises) or a value written into every qvel just before that env step."""
    plan: dict[int, tuple[int, object]] = {}
    real_make_env = pamae.evaluation.engine.make_env

    def make_env(*args, **kwargs):
        env = real_make_env(*args, **kwargs)
        reset_episode, step = env.reset_episode, env.step
        episode = {"seed": None, "t": 0}

        def faulty_reset(seed):
            episode.update(seed=seed, t=0)
            if plan.get(seed, (None, None))[1] == "reset":
                raise RuntimeError("scene does not fit")
            return reset_episode(seed)

        def faulty_step(action):
            at, value = plan.get(episode["seed"], (None, None))
            if episode["t"] == at:
                env.sim.data.qvel[:] = value
            episode["t"] += 1
            return step(action)

        env.reset_episode, env.step = faulty_reset, faulty_step
        return env

    monkeypatch.setattr(pamae.evaluation.engine, "make_env", make_env)
    return plan


@pytest.mark.parametrize("value", [1e12, np.nan])
def test_a_blow_up_is_a_physics_failure_and_the_next_trial_on_its_env_is_clean(faults, value):
    faults[600] = (3, value)
    episodes, _ = evaluate(
        ZeroPolicy(), TASK, 0, 2, 600, 4, THRESHOLDS, FULL, show_progress=False, max_steps=6, batch=1
    )
    blown, clean = episodes.to_dict("records")
    assert blown["failure"] == "physics: mjWARN_BADQVEL (Nan, Inf or huge value in QVEL at DOF 0), step 3"
    assert not blown["success"] and blown["steps"] == 4
    assert clean["env_seed"] == 601 and clean["failure"] == "" and clean["steps"] == 6  # counters rebased


def test_a_scene_that_fails_to_reset_is_recorded_and_its_batch_runs_on(faults):
    faults[611] = (0, "reset")
    episodes, _ = evaluate(
        ZeroPolicy(), TASK, 0, 2, 610, 4, THRESHOLDS, FULL, show_progress=False, max_steps=4
    )
    failed = episodes.set_index("env_seed")["failure"]
    assert failed[611].startswith("reset: RuntimeError: scene does not fit | ") and failed[610] == ""
    assert episodes.set_index("env_seed")["steps"].tolist() == [4, 0]


class NanAction(ZeroPolicy):
    """Plans a NaN arm action from step 4 on."""

    def chunk(self, memory, obs, history):
        actions, routing = super().chunk(memory, obs, history)
        if history["t"] >= 4:
            actions[:, 0] = np.nan
        return actions, routing


def test_a_nan_action_is_a_physics_failure():
    episodes, chunks = evaluate(
        NanAction(), TASK, 0, 1, 620, 4, THRESHOLDS, FULL, show_progress=False, max_steps=12
    )
    (row,) = episodes.to_dict("records")
    assert row["failure"] == "physics: non-finite action (dims 0), step 4"
    assert not row["success"] and row["steps"] == 5
    assert chunks["start_step"].tolist() == [0, 4]


class CrashingNewEpisode(ZeroPolicy):
    def new_episode(self, seed: int):
        raise KeyError(f"no flow noise for seed {seed}")


def test_a_policy_that_raises_at_its_reset_stops_the_job():
    with pytest.raises(
        PolicyError, match=rf"^eval {TASK} seed 1: policy raised on trial 0 \(env seed 632, step 0\)"
    ):
        evaluate(CrashingNewEpisode(), TASK, 1, 2, 630, 4, THRESHOLDS, FULL, show_progress=False, max_steps=4)


def test_the_eval_command_fails_on_a_policy_exception(tmp_path, monkeypatch):
    import pamae.models.policy

    monkeypatch.setattr(pamae.models.policy, "load_policy", lambda *args, **kwargs: CrashingPolicy())
    (tmp_path / "model.pt").write_bytes(b"")
    args = parse("--max-steps", "12", "--method", "pi0")
    args.policy, args.out, args.routing_out = (
        tmp_path / name for name in ("model.pt", "e.parquet", "r.parquet")
    )
    with pytest.raises(
        PolicyError, match=rf"eval {TASK} seed 0: policy raised on trial 0 \(env seed 900, step 8\)"
    ):
        pamae.evaluation.eval.run(args)
    assert not args.out.exists()  # no table that looks like a finished evaluation
