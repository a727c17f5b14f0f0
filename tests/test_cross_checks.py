"""Wrong inputs are refused, not used: labels of another store, an
intermediate checkpoint given to evaluation, stored actions outside [-1, 1] or non-finite."""

import argparse
import re

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from _policy_data import run_train, tiny_config

from pamae.data.dataset import DemoData, store_fingerprint
from pamae.data.labels import FINGERPRINT_KEY, demos_fingerprint, write_labels
from pamae.data.store import DATA_FILE, StoreError, check_frame_values, read_store
from pamae.data.store_write import write_store
from pamae.models.checkpoint import CheckpointError, check_finished, load_checkpoint
from pamae.models.policy import load_policy

torch.set_num_threads(1)


def rewritten(store_dir, out, edit=None, **info):
    """A copy of a store written again by write_store, its frames changed by `edit` in place."""
    store = read_store(store_dir)
    frames = store.frames.copy()
    if edit is not None:
        edit(frames)
    write_store(out, {**store.info, **info}, store.episodes, frames)
    return out


# labels --------------------------------------------------------------------------------------


def test_labels_of_their_own_store_load(stores):
    demos, labels = stores
    data = DemoData(demos, labels)
    expected = np.concatenate([pd.read_parquet(path)["phase"].to_numpy() for path in labels])
    assert data.has_labels and data.phase.tolist() == expected.tolist()


def test_labels_written_by_pamae_label_load_for_the_store_and_its_rendered_copy(stores, tmp_path, capsys):
    import pamae.data.labels as labels_module

    demos = rewritten(stores[0][0], tmp_path / "demos", task="cup_upright")
    out = tmp_path / "labels.parquet"
    parser = argparse.ArgumentParser()
    labels_module.add_arguments(parser)
    labels_module.run(parser.parse_args(["--demos", str(demos), "--out", str(out)]))
    assert f"-> {out}" in capsys.readouterr().out
    rendered = rewritten(demos, tmp_path / "rendered", image_size=16)
    assert DemoData([rendered], [out]).phase.tolist() == pd.read_parquet(out)["phase"].tolist()


def test_labels_of_another_store_are_refused_naming_both_files(stores):
    demos, labels = stores
    swapped = (
        re.escape(f"{labels[1]} holds the labels of the store {demos[1]}")
        + ".*"
        + re.escape(f"not of the store {demos[0]}")
    )
    with pytest.raises(ValueError, match=swapped):
        DemoData(demos, labels[::-1])


def test_labels_without_a_fingerprint_are_refused_with_the_command_to_rerun(stores, tmp_path):
    demos, labels = stores
    old = tmp_path / "old_labels.parquet"
    pq.write_table(pq.read_table(labels[0]).replace_schema_metadata(None), old)
    with pytest.raises(
        ValueError, match=re.escape(f"{old} records no store fingerprint") + ".*rerun `pamae label"
    ):
        DemoData(demos[:1], [old])


def test_labels_fit_the_rendered_copy_of_their_store(stores, tmp_path):
    """Labels are made from demos/<task> and trained on with rendered/<task>: rendering changes
    info.json (so store_fingerprint) but not the labeler's inputs."""
    demos, labels = stores
    rendered = rewritten(demos[0], tmp_path / "rendered", image_size=16)
    assert store_fingerprint(rendered) != store_fingerprint(demos[0])
    assert demos_fingerprint(rendered) == demos_fingerprint(demos[0])
    assert DemoData([rendered], labels[:1]).phase.tolist() == DemoData(demos[:1], labels[:1]).phase.tolist()


def test_labels_of_recollected_demos_are_refused(stores, tmp_path):
    """Same task, same episodes and frames, different trajectories: the fingerprint sees p_t."""
    demos, labels = stores

    def move(frames):
        frames["observation.eef_pos"] = [p + np.float32(0.01) for p in frames["observation.eef_pos"]]

    other = rewritten(demos[0], tmp_path / "other", move)
    with pytest.raises(ValueError, match=re.escape(f"not of the store {other}")):
        DemoData([other], labels[:1])


def test_label_values_are_those_written_without_a_fingerprint(stores, tmp_path):
    demos, labels = stores
    table = pd.read_parquet(labels[0])
    write_labels(table, tmp_path / "labels.parquet", demos[0])
    written = pq.read_table(tmp_path / "labels.parquet")
    assert written.equals(pa.Table.from_pandas(table, preserve_index=False), check_metadata=False)
    assert written.schema.metadata[FINGERPRINT_KEY].decode() == demos_fingerprint(demos[0])


# checkpoints ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pretrain_run(tmp_path_factory, stores):
    """A two-step pretraining stopped after step 1 (last.pt), then resumed to its model.pt."""
    root = tmp_path_factory.mktemp("run")
    config = tiny_config(root / "config.yaml", pretrain_steps=2, checkpoint_every=1)
    out = root / "pre"
    run_train(config, "pretrain", "pi0", out, stores[0][:1], None, None, "--until", "1")
    intermediate = root / "last_step1.pt"
    intermediate.write_bytes((out / "last.pt").read_bytes())
    run_train(config, "pretrain", "pi0", out, stores[0][:1], None, None, "--resume")
    return intermediate, out / "model.pt"


def test_an_intermediate_checkpoint_is_refused_by_evaluation(pretrain_run):
    intermediate, _ = pretrain_run
    assert load_checkpoint(intermediate)["step"] == 1
    message = (
        re.escape(f"{intermediate} is an intermediate checkpoint (step 1 of 2")
        + ".*model.pt of a finished run"
    )
    with pytest.raises(CheckpointError, match=message):
        load_policy(intermediate)


def test_a_finished_pretraining_checkpoint_is_accepted(pretrain_run):
    _, final = pretrain_run
    data = load_checkpoint(final)
    assert data["stage"] == "pretrain" and data["step"] == data["total_steps"] == 2
    assert load_policy(final).horizon > 0


def test_intermediate_fine_tune_checkpoints_are_refused_too():
    with pytest.raises(
        CheckpointError, match=r"ft/last.pt is an intermediate checkpoint \(step 3 of 6, stage 'finetune'"
    ):
        check_finished({"stage": "finetune", "step": 3, "total_steps": 6}, "ft/last.pt")
    check_finished({"stage": "finetune", "step": 6, "total_steps": 6}, "ft/model.pt")


# stored values -------------------------------------------------------------------------------


def set_value(key, episode, frame, dim, value):
    def edit(frames):
        row = frames.index[(frames["episode_index"] == episode) & (frames["frame_index"] == frame)][0]
        if dim is None:
            frames.loc[row, key] = value
        else:
            vector = np.array(frames.at[row, key])
            vector[dim] = value
            frames.at[row, key] = vector

    return edit


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")  # write_store's stats of an inf
@pytest.mark.parametrize(
    ("key", "dim", "value", "shown", "what"),
    [
        ("action", 2, 827.3, "827.3", "outside"),
        ("action", 6, -1.001, "-1.001", "outside"),
        ("action", 0, np.nan, "nan", "not finite"),
        ("observation.state", 4, np.inf, "inf", "not finite"),
        ("observation.gripper", None, -np.inf, "-inf", "not finite"),
    ],
)
def test_bad_stored_values_are_refused_naming_file_row_and_value(
    stores, tmp_path, key, dim, value, shown, what
):
    demos, _ = stores
    bad = rewritten(demos[0], tmp_path / "bad", set_value(key, 1, 4, dim, value))
    row = int(read_store(demos[0]).episodes.set_index("episode_index").loc[1, "dataset_from_index"]) + 4
    name = key if dim is None else f"{key}[{dim}]"
    message = re.escape(f"{bad / DATA_FILE}: row {row} (episode 1, frame 4) has {name} = {shown}, {what}")
    with pytest.raises(StoreError, match=message):
        read_store(bad)
    with pytest.raises(StoreError, match=message):
        DemoData([bad])


def test_actions_at_the_range_ends_load(stores, tmp_path):
    demos, _ = stores
    edges = rewritten(demos[0], tmp_path / "edges", set_value("action", 0, 0, 0, -1.0))
    action = DemoData([edges]).action
    assert action.abs().max().item() == 1.0 and action[0, 0].item() == -1.0


def test_the_value_check_is_vectorized_on_a_realistic_store_size():
    """200 000 frames, about 3x a task store of the largest scale (200 demos of up to ~300
    frames): vectorized, so tens of milliseconds (measured in the issue-17 report)."""
    n = 200_000
    rng = np.random.default_rng(0)
    table = pa.table(
        {
            "episode_index": np.repeat(np.arange(n // 400), 400),
            "frame_index": np.tile(np.arange(400), n // 400),
            "observation.state": pa.FixedSizeListArray.from_arrays(
                rng.normal(size=n * 11).astype(np.float32), 11
            ),
            "action": pa.FixedSizeListArray.from_arrays(rng.uniform(-1, 1, n * 7).astype(np.float32), 7),
            "observation.gripper": rng.uniform(0, 1, n).astype(np.float32),
        }
    )
    check_frame_values(table, DATA_FILE)


def eval_args(policy, out_dir, *extra):
    from pamae.evaluation.eval import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    argv = f"--scale smoke --policy {policy} --task drawer_cycle --seed 0 --trials 1 --execute 4"
    argv += " --eval-seed-start 900"
    argv += f" --delta-g 0.02 --delta-v 0.003 --delta-c 0.85 --max-steps 4 --out {out_dir}/e.parquet"
    argv += f" --routing-out {out_dir}/r.parquet"
    return parser.parse_args([*argv.split(), *extra])


def test_eval_refuses_a_checkpoint_named_as_another_method_and_an_existing_out(pretrain_run, tmp_path):
    from pamae.evaluation.eval import run

    model = pretrain_run[1]
    with pytest.raises(ValueError, match="--method pamae_pi0: .* is a pi0 checkpoint"):
        run(eval_args(model, tmp_path, "--method", "pamae_pi0"))
    run(eval_args(model, tmp_path, "--method", "pi0_noisy", "--action-noise", "0.1"))  # a variant: named
    written = (tmp_path / "e.parquet").read_bytes()
    with pytest.raises(FileExistsError, match="e.parquet already exists; pass --overwrite"):
        run(eval_args(model, tmp_path, "--method", "pi0"))
    assert (tmp_path / "e.parquet").read_bytes() == written
    run(eval_args(model, tmp_path, "--method", "pi0", "--overwrite"))
    assert pd.read_parquet(tmp_path / "e.parquet")["method"].tolist() == ["pi0"]


def test_a_missing_key_names_itself_and_where_it_was_read(capsys, monkeypatch):
    import pamae.cli
    import pamae.data.demo_summary

    def lacks_method(args):
        return {}["method"]

    monkeypatch.setattr(pamae.data.demo_summary, "run", lacks_method)
    argv = ["data-summary", "--demos", "d", "--labels", "l", "--out", "o.csv", "--scale", "smoke"]
    assert pamae.cli.main(argv) == 1
    err = capsys.readouterr().err
    assert re.search(
        r"pamae data-summary: error: missing key 'method' \(read at .*test_cross_checks.py:\d+\)", err
    )
