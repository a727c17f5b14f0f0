"""Collection, replay and rendering on a real task (a few short episodes)."""

import json

import numpy as np
import pytest

from pamae.cli import main as pamae_main
from pamae.data.collect import collect
from pamae.data.env_state import read_env_state, read_grounding_targets, read_pointing
from pamae.data.render import decode_png, render_store, restore_episode
from pamae.data.store import DATA_FILE, IMAGE_KEYS, read_store
from pamae.models.model_config import ENV_STATE_DIM, STATE_DIM
from pamae.tasks.sim import robosuite

TASK = "table_cleaning"
# max |qpos| difference (m / rad) between a replay and the recording over whole episodes; the
# solver's warm start is not part of the flattened state, so contacts add ~1e-6 (measured)
REPLAY_TOLERANCE = 1e-5


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / TASK
    collect(TASK, episodes=2, seed=0, out=out, show_progress=False)
    return out


def test_store_records_expert_and_env_args(demos):
    store = read_store(demos)
    assert store.info["expert"]["successes"] == 2
    assert store.info["expert"]["attempts"] >= 2
    assert store.info["env_args"]["env_name"] == "TableCleaning"
    assert store.info["fps"] == 20
    assert {"robosuite", "mujoco", "numpy", "pyarrow"} <= set(store.info["versions"])
    assert store.episodes["success"].all()
    assert store.episodes["length"].sum() == len(store.frames)
    assert store.vectors("action").shape[1] == 7
    assert store.vectors("observation.state").shape[1] == STATE_DIM
    first = store.episodes.iloc[0]
    assert first["model_file"].lstrip().startswith("<mujoco")
    assert json.loads(first["ep_meta"])["instruction"] == first["instruction"]


def test_collection_is_deterministic(demos, tmp_path):
    again = tmp_path / "again"
    collect(TASK, episodes=2, seed=0, out=again, show_progress=False)
    a, b = read_store(demos), read_store(again)
    assert a.vectors("action").tobytes() == b.vectors("action").tobytes()
    assert a.vectors("sim_state").tobytes() == b.vectors("sim_state").tobytes()
    assert a.episodes["seed"].tolist() == b.episodes["seed"].tolist()


def test_other_seed_gives_other_demos(demos, tmp_path):
    other = tmp_path / "other"
    collect(TASK, episodes=1, seed=50, out=other, show_progress=False)
    first = read_store(demos).vectors("sim_state")[0]
    assert not np.allclose(first, read_store(other).vectors("sim_state")[0])


def test_fresh_env_replays_recorded_actions_exactly(demos):
    store = read_store(demos)
    env = robosuite.make(store.info["env_args"]["env_name"], **store.info["env_args"]["env_kwargs"])
    for _, episode in store.episodes.iterrows():
        frames = store.episode_frames(episode["episode_index"])
        states = np.stack(frames["sim_state"].to_numpy())
        restore_episode(env, episode)
        env.sim.set_state_from_flattened(states[0])
        env.sim.forward()
        errors = []
        nq = env.sim.model.nq
        for t, action in enumerate(frames["action"].to_numpy()[:-1]):
            env.step(np.asarray(action, dtype=np.float64))
            qpos = env.sim.get_state().flatten()[1 : 1 + nq]
            errors.append(np.abs(qpos - states[t + 1][1 : 1 + nq]).max())
        assert max(errors) < REPLAY_TOLERANCE, f"episode {episode['episode_index']}: error {max(errors):.2e}"
    env.close()


def test_render_fills_both_cameras_at_the_requested_size(demos, tmp_path):
    rendered = render_store(demos, tmp_path / "rendered", size=32, show_progress=False)
    assert rendered.has_images
    assert rendered.info["image_size"] == 32
    original = read_store(demos)
    assert rendered.vectors("action").tobytes() == original.vectors("action").tobytes()
    for key in IMAGE_KEYS:
        first, last = decode_png(rendered.frames[key].iloc[0]), decode_png(rendered.frames[key].iloc[-1])
        assert first.shape == (32, 32, 3) and first.dtype == np.uint8
        assert first.std() > 5, f"{key} looks blank"
        assert not np.array_equal(first, last), f"{key} does not change over the episode"


def test_render_is_deterministic(demos, tmp_path):
    a = render_store(demos, tmp_path / "a", size=16, show_progress=False)
    b = render_store(demos, tmp_path / "b", size=16, show_progress=False)
    for key in IMAGE_KEYS:
        assert a.frames[key].tolist() == b.frames[key].tolist()


def test_env_state_cli_records_what_the_env_reads_at_each_frame(capsys, demos, tmp_path):
    """`pamae env-state`: each row is `environment_state()` of the scene restored at that frame;
    Table-Cleaning's 6 objects and bins and its 2 one-hots fill all ENV_STATE_DIM numbers."""
    out = tmp_path / "env.parquet"
    assert run_cli(capsys, "env-state", "--demos", str(demos), "--out", str(out))[0] == 0
    store = read_store(demos)
    values = read_env_state(out, store.frames, demos)
    assert values.shape == (len(store.frames), ENV_STATE_DIM) and values.dtype == np.float32
    env = robosuite.make(store.info["env_args"]["env_name"], **store.info["env_args"]["env_kwargs"])
    episode = store.episodes.iloc[0]
    restore_episode(env, episode)
    last = int(episode["dataset_to_index"]) - 1
    env.sim.set_state_from_flattened(np.asarray(store.frames["sim_state"].iloc[last]))
    env.sim.forward()
    np.testing.assert_array_equal(values[last], env.environment_state())
    env.close()
    heights = values[0][2 : 6 * 7 : 7]  # z of each of the 6 objects' (pos, quat)
    assert (heights > 0.75).all()  # on the table (its top at 0.8 m)
    assert values[0][-6:].sum() == 2  # the instruction's object and bin, one-hot
    assert np.abs(values[last] - values[0]).max() > 0.05  # something was carried
    # the grounding target: the named object's position, then the named bin's, at every frame
    targets = read_grounding_targets(out, store.frames, demos)
    named, named_bin = values[:, 42:46].argmax(1), values[:, 46:48].argmax(1)
    rows = np.arange(len(values))
    positions = values[:, :42].reshape(-1, 6, 7)[:, :, :3]  # 4 objects, then 2 bins
    np.testing.assert_array_equal(targets[:, :3], positions[rows, named])
    np.testing.assert_array_equal(targets[:, 3:], positions[rows, 4 + named_bin])
    # the pointing targets: every object and bin by its instruction words, in the env state's order
    names, pointed = read_pointing(out, store.frames, demos)
    assert names == ["red cube", "green cylinder", "blue bar", "yellow ball", "purple bin", "black bin"]
    np.testing.assert_array_equal(pointed, positions)


def run_cli(capsys, *argv):
    code = pamae_main(list(argv))
    return code, capsys.readouterr().err


def test_cli_rejects_unknown_task(capsys, tmp_path):
    code, err = run_cli(
        capsys,
        "collect",
        "--task",
        "dish_washing",
        "--episodes",
        "1",
        "--seed",
        "0",
        "--out",
        str(tmp_path / "x"),
    )
    assert code == 1 and "unknown task 'dish_washing'" in err and "drawer_cycle" in err
    assert not (tmp_path / "x").exists()


def test_cli_rejects_non_positive_episodes(capsys, tmp_path):
    code, err = run_cli(
        capsys, "collect", "--task", TASK, "--episodes", "0", "--seed", "0", "--out", str(tmp_path / "x")
    )
    assert code == 1 and "--episodes must be positive, got 0" in err
    assert not (tmp_path / "x").exists()


def test_cli_refuses_existing_output(capsys, demos):
    code, err = run_cli(
        capsys, "collect", "--task", TASK, "--episodes", "1", "--seed", "0", "--out", str(demos)
    )
    assert code == 1 and "already exists; pass --overwrite" in err
    code, err = run_cli(capsys, "label", "--demos", str(demos), "--out", str(demos / DATA_FILE))
    assert code == 1 and "already exists" in err


def test_cli_names_missing_and_corrupt_stores(capsys, tmp_path):
    code, err = run_cli(
        capsys, "render", "--demos", str(tmp_path / "none"), "--out", str(tmp_path / "r"), "--size", "32"
    )
    assert code == 1 and "does not exist" in err
    (tmp_path / "broken" / "meta").mkdir(parents=True)
    (tmp_path / "broken" / "meta" / "info.json").write_text("{")
    code, err = run_cli(
        capsys, "label", "--demos", str(tmp_path / "broken"), "--out", str(tmp_path / "l.parquet")
    )
    assert code == 1 and "incomplete" in err
    assert not (tmp_path / "r").exists() and not (tmp_path / "l.parquet").exists()


def test_label_cli_writes_three_phases_per_episode(capsys, demos, tmp_path):
    import pandas as pd

    out = tmp_path / "labels.parquet"
    code, _ = run_cli(capsys, "label", "--demos", str(demos), "--out", str(out))
    assert code == 0
    labels = pd.read_parquet(out)
    assert len(labels) == len(read_store(demos).frames)
    assert (labels.groupby("episode_index")["phase"].nunique() == 3).all()
