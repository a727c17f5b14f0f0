"""Stores follow LeRobotDataset v3.0's layout, checked without lerobot installed
(scripts/check_lerobot.sh loads real stores with lerobot 0.4.4 itself)."""

import io
import json
import shutil

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from _policy_data import INSTRUCTIONS, make_store
from PIL import Image

from pamae.data.store import (
    DATA_FILE,
    EPISODES_FILE,
    IMAGE_KEYS,
    INFO_FILE,
    INFO_KEYS,
    LEGACY_EPISODES_FILE,
    STATS_FILE,
    TASKS_FILE,
    StoreError,
    read_store,
)
from pamae.data.store_write import write_store

# lerobot 0.4.4's own episode columns (lerobot_dataset.py, v30/convert_dataset_v21_to_v30.py)
LEROBOT_EPISODE_COLUMNS = {
    "episode_index",
    "tasks",
    "length",
    "data/chunk_index",
    "data/file_index",
    "meta/episodes/chunk_index",
    "meta/episodes/file_index",
    "dataset_from_index",
    "dataset_to_index",
}
ARROW_OF_DTYPE = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64()}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root, _ = make_store(tmp_path_factory.mktemp("lerobot"), task_index=1, episodes=4, image_size=32)
    return root


def test_files_are_where_lerobot_looks(store):
    for part in (INFO_FILE, TASKS_FILE, EPISODES_FILE, STATS_FILE, DATA_FILE):
        assert (store / part).is_file(), part
    assert str(EPISODES_FILE) == "meta/episodes/chunk-000/file-000.parquet"
    assert str(DATA_FILE) == "data/chunk-000/file-000.parquet"
    assert not (store / LEGACY_EPISODES_FILE).exists()


def test_info_has_the_v3_keys(store):
    info = json.loads((store / INFO_FILE).read_text())
    assert set(INFO_KEYS) <= set(info)
    assert info["codebase_version"] == "v3.0"
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["data_path"].format(chunk_index=0, file_index=0) == str(DATA_FILE)
    assert info["video_path"] is None
    assert info["splits"] == {"train": "0:4"} and info["total_episodes"] == 4
    assert info["total_tasks"] == len(pd.read_parquet(store / TASKS_FILE))
    assert info["fps"] == 20 and "robot_type" in info
    assert isinstance(info["chunks_size"], int) and isinstance(info["data_files_size_in_mb"], int)


def test_features_describe_every_column_with_shape_and_names(store):
    features = json.loads((store / INFO_FILE).read_text())["features"]
    schema = pq.read_schema(store / DATA_FILE)
    assert set(features) == set(schema.names)
    for name, feature in features.items():
        assert {"dtype", "shape", "names"} <= set(feature), name
        arrow = schema.field(name).type
        if feature["dtype"] == "image":
            assert feature["shape"] == [32, 32, 3]
            assert feature["names"] == ["height", "width", "channel"]
            assert arrow == pa.struct([("bytes", pa.binary()), ("path", pa.string())])
        elif feature["shape"] == [1]:
            assert arrow == ARROW_OF_DTYPE[feature["dtype"]], name
        else:  # what HF datasets' Sequence(length=n) reads: a fixed-size list
            assert pa.types.is_fixed_size_list(arrow), name
            assert (
                arrow.list_size == feature["shape"][0]
                and arrow.value_type == ARROW_OF_DTYPE[feature["dtype"]]
            )


def test_tasks_table_is_indexed_by_instruction_and_frames_point_at_its_rows(store):
    tasks = pd.read_parquet(store / TASKS_FILE)
    assert sorted(tasks.index) == sorted(INSTRUCTIONS)  # the store's episodes use both
    assert tasks["task_index"].tolist() == list(range(len(tasks)))
    episodes = pd.read_parquet(store / EPISODES_FILE).set_index("episode_index")
    frames = pq.read_table(store / DATA_FILE, columns=["episode_index", "task_index"]).to_pandas()
    for episode, task_index in frames.itertuples(index=False):
        assert (
            tasks.index[task_index] == episodes.loc[episode, "instruction"]
        )  # what lerobot's item["task"] is
    assert (episodes["task_index"] == tasks.loc[episodes["instruction"], "task_index"].to_numpy()).all()


def test_one_instruction_store_has_task_index_zero(tmp_path):
    root, _ = make_store(tmp_path, task_index=3, episodes=2)
    store = read_store(root)
    store.episodes["instruction"] = INSTRUCTIONS[0]
    write_store(tmp_path / "one", store.info, store.episodes, store.frames)
    assert len(pd.read_parquet(tmp_path / "one" / TASKS_FILE)) == 1
    assert set(read_store(tmp_path / "one").frames["task_index"]) == {0}


def test_episodes_table_has_lerobot_columns_and_ours(store):
    episodes = pd.read_parquet(store / EPISODES_FILE)
    assert LEROBOT_EPISODE_COLUMNS <= set(episodes.columns)
    assert {"seed", "success", "instruction", "model_file", "ep_meta", "task_index"} <= set(episodes.columns)
    assert [list(t) for t in episodes["tasks"]] == [[i] for i in episodes["instruction"]]
    for column in (
        "data/chunk_index",
        "data/file_index",
        "meta/episodes/chunk_index",
        "meta/episodes/file_index",
    ):
        assert (episodes[column] == 0).all()
    frames = pq.read_table(store / DATA_FILE, columns=["index", "episode_index"]).to_pandas()
    for row in episodes.itertuples(index=False):
        rows = frames.iloc[row.dataset_from_index : row.dataset_to_index]
        assert (rows["episode_index"] == row.episode_index).all() and len(rows) == row.length


def test_image_columns_hold_png_bytes_that_read_store_hands_back(store):
    table = pq.read_table(store / DATA_FILE, columns=list(IMAGE_KEYS))
    first = table.column(IMAGE_KEYS[0])[0].as_py()
    assert first["path"] is None
    assert np.asarray(Image.open(io.BytesIO(first["bytes"]))).shape == (32, 32, 3)
    frames = read_store(store).frames
    assert frames[IMAGE_KEYS[0]].iloc[0] == first["bytes"]  # the Store API is unchanged


def test_stats_cover_images_per_channel(store):
    stats = json.loads((store / STATS_FILE).read_text())
    for key in IMAGE_KEYS:
        assert np.asarray(stats[key]["mean"]).shape == (3, 1, 1)
        assert 0 <= np.min(stats[key]["min"]) and np.max(stats[key]["max"]) <= 1
    assert len(stats["action"]["mean"]) == 7


def test_other_codebase_version_is_refused(store, tmp_path):
    copy = tmp_path / "old"
    shutil.copytree(store, copy)
    info = json.loads((copy / INFO_FILE).read_text())
    info["codebase_version"] = "v2.1"
    (copy / INFO_FILE).write_text(json.dumps(info))
    with pytest.raises(StoreError, match=r"info\.json has codebase_version 'v2\.1'"):
        read_store(copy)


def test_store_of_the_older_layout_is_named(store, tmp_path):
    copy = tmp_path / "legacy"
    shutil.copytree(store, copy)
    shutil.move(copy / EPISODES_FILE, copy / LEGACY_EPISODES_FILE)
    with pytest.raises(StoreError, match="episodes/chunk-000/file-000.parquet is missing.*older layout"):
        read_store(copy)
