"""The Parquet store: schema, round trip, atomic writes and errors that name the file."""

import json

import numpy as np
import pandas as pd
import pytest

from pamae.data.store import (
    DATA_FILE,
    EPISODES_FILE,
    INFO_FILE,
    REQUIRED_EPISODE_COLUMNS,
    REQUIRED_FRAME_COLUMNS,
    STATS_FILE,
    StoreError,
    read_store,
)
from pamae.data.store_write import write_store


def synthetic_tables(lengths=(3, 2)):
    rng = np.random.default_rng(0)
    frames, episodes, start = [], [], 0
    for ep, n in enumerate(lengths):
        for t in range(n):
            frames.append(
                {
                    "index": start + t,
                    "episode_index": ep,
                    "frame_index": t,
                    "timestamp": np.float32(t / 20),
                    "task_index": 1,
                    "observation.state": rng.normal(size=9).astype(np.float32),
                    "action": rng.uniform(-1, 1, 7).astype(np.float32),
                    "sim_state": rng.normal(size=20),
                    "observation.eef_pos": rng.normal(size=3).astype(np.float32),
                    "observation.gripper": np.float32(1.0),
                    "expert_stage": t,
                }
            )
        episodes.append(
            {
                "episode_index": ep,
                "length": n,
                "seed": ep,
                "success": True,
                "instruction": "do it",
                "task_index": 1,
                "model_file": "<mujoco/>",
                "ep_meta": "{}",
                "dataset_from_index": start,
                "dataset_to_index": start + n,
            }
        )
        start += n
    return pd.DataFrame(frames), pd.DataFrame(episodes)


def test_round_trip_keeps_values_and_writes_lerobot_layout(tmp_path):
    frames, episodes = synthetic_tables()
    write_store(tmp_path / "s", {"fps": 20}, episodes, frames)
    for part in (INFO_FILE, EPISODES_FILE, DATA_FILE, STATS_FILE):
        assert (tmp_path / "s" / part).is_file()
    store = read_store(tmp_path / "s")
    assert store.info["codebase_version"] == "v3.0"
    assert store.info["total_frames"] == 5 and store.info["total_episodes"] == 2
    assert store.info["features"]["action"] == {"dtype": "float32", "shape": [7], "names": None}
    assert store.info["features"]["sim_state"]["dtype"] == "float64"
    np.testing.assert_array_equal(store.vectors("action"), np.stack(frames["action"]))
    np.testing.assert_array_equal(store.vectors("sim_state"), np.stack(frames["sim_state"]))
    assert set(REQUIRED_FRAME_COLUMNS) <= set(store.frames.columns)
    assert set(REQUIRED_EPISODE_COLUMNS) <= set(store.episodes.columns)
    stats = json.loads((tmp_path / "s" / STATS_FILE).read_text())
    np.testing.assert_allclose(stats["action"]["mean"], np.stack(frames["action"]).mean(0), rtol=1e-6)


def test_existing_output_is_refused_without_overwrite(tmp_path):
    frames, episodes = synthetic_tables()
    write_store(tmp_path / "s", {"fps": 20}, episodes, frames)
    with pytest.raises(FileExistsError, match="--overwrite"):
        write_store(tmp_path / "s", {"fps": 20}, episodes, frames)
    write_store(tmp_path / "s", {"fps": 20, "note": "second"}, episodes, frames, overwrite=True)
    assert read_store(tmp_path / "s").info["note"] == "second"


def test_failed_write_leaves_nothing_behind(tmp_path):
    frames, episodes = synthetic_tables()
    with pytest.raises(StoreError, match="required columns"):
        write_store(tmp_path / "s", {"fps": 20}, episodes, frames.drop(columns=["action"]))
    assert list(tmp_path.iterdir()) == []


def test_missing_directory_is_named(tmp_path):
    with pytest.raises(StoreError, match="does not exist"):
        read_store(tmp_path / "absent")


def test_missing_part_is_named(tmp_path):
    frames, episodes = synthetic_tables()
    write_store(tmp_path / "s", {"fps": 20}, episodes, frames)
    (tmp_path / "s" / DATA_FILE).unlink()
    with pytest.raises(StoreError, match="file-000.parquet is missing"):
        read_store(tmp_path / "s")


def test_corrupt_parquet_is_reported(tmp_path):
    frames, episodes = synthetic_tables()
    write_store(tmp_path / "s", {"fps": 20}, episodes, frames)
    (tmp_path / "s" / DATA_FILE).write_bytes(b"not parquet")
    with pytest.raises(StoreError, match=r"s/data/chunk-000/file-000.parquet is damaged: it holds 11 bytes"):
        read_store(tmp_path / "s")
    info = json.loads((tmp_path / "s" / INFO_FILE).read_text())
    del info["pamae_files"]  # a store of an older pamae: read unverified, pyarrow's error named
    (tmp_path / "s" / INFO_FILE).write_text(json.dumps(info))
    with pytest.raises(StoreError, match=r"s/data/chunk-000/file-000.parquet is not a readable Parquet file"):
        read_store(tmp_path / "s")


def test_totals_that_disagree_are_reported(tmp_path):
    frames, episodes = synthetic_tables()
    write_store(tmp_path / "s", {"fps": 20}, episodes, frames)
    info = json.loads((tmp_path / "s" / INFO_FILE).read_text())
    info["total_frames"] = 99
    (tmp_path / "s" / INFO_FILE).write_text(json.dumps(info))
    with pytest.raises(StoreError, match="99 frames"):
        read_store(tmp_path / "s")
