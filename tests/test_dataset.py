"""Demo datasets: global frame table, action chunks with end padding, pairs, phi, labels, images."""

import io

import numpy as np
import pandas as pd
import pytest
import torch
from PIL import Image

from pamae.common.features import episode_phi
from pamae.data.dataset import DemoData, FrameDataset, PairDataset
from pamae.data.labels import write_labels
from pamae.data.store import read_store
from pamae.data.store_write import write_store
from pamae.data.tokenizer import WordTokenizer

torch.set_num_threads(1)


def test_frames_chunks_and_phi(stores):
    demos, labels = stores
    data = DemoData(demos, labels, load_images=True)
    first = read_store(demos[0])
    assert data.num_frames == len(first.frames) + len(read_store(demos[1]).frames)
    assert data.images.shape == (data.num_frames, 2, 16, 16, 3) and data.images.dtype == torch.uint8
    png = first.frames["observation.images.wrist"].iloc[4]
    np.testing.assert_array_equal(data.images[4, 1].numpy(), np.asarray(Image.open(io.BytesIO(png))))
    assert data.sources[1].start == len(first.frames) and data.has_labels
    tok = WordTokenizer.build(data.instructions)
    ds = FrameDataset(data, tok, horizon=4, max_tokens=8, t95=data.t95())
    n0 = int(data.lengths[0])
    last = ds.frames(torch.tensor([n0 - 2]))  # second-to-last frame of episode 0
    action = torch.from_numpy(np.stack(first.episode_frames(0)["action"].to_numpy()))
    torch.testing.assert_close(
        last["actions"][0], torch.stack([action[-2], action[-1], action[-1], action[-1]])
    )
    assert last["action_mask"][0].tolist() == [True, True, False, False]
    assert last["future_index"].item() == n0 - 1 and last["first_index"].item() == 0
    assert last["progress"].item() == pytest.approx((n0 - 2) / (n0 - 1))
    episode = first.episode_frames(0)
    expected = episode_phi(
        episode["observation.gripper"].to_numpy(), np.stack(episode["action"].to_numpy()), data.t95()
    )
    torch.testing.assert_close(ds.phi[:n0], torch.from_numpy(expected))
    labels0 = pd.read_parquet(labels[0])
    assert (
        ds.frames(torch.arange(n0))["phase"].tolist() == labels0[labels0.episode_index == 0]["phase"].tolist()
    )
    item = ds[3]
    assert item["actions"].shape == (4, 7) and item["images"].shape == (2, 16, 16, 3)


def test_pairs_are_adjacent_frames_of_one_episode(stores):
    demos, labels = stores
    data = DemoData(demos, labels)
    ds = PairDataset(data, WordTokenizer.build(data.instructions), horizon=4, max_tokens=8, t95=data.t95())
    assert len(ds) == data.num_frames - len(data.lengths)  # every frame but each episode's first
    batch = ds.__getitems__(list(range(len(ds))))
    prev, cur = batch["prev"]["index"], batch["cur"]["index"]
    assert torch.equal(prev + 1, cur)
    assert torch.equal(data.episode[prev], data.episode[cur])
    assert "images" not in batch["cur"]  # not loaded
    assert ds[0]["cur"]["index"].item() == 1


def test_label_errors_name_the_file(stores, tmp_path):
    demos, labels = stores
    with pytest.raises(ValueError, match="one per store"):
        DemoData(demos, labels[:1])
    broken = tmp_path / "labels.parquet"
    write_labels(pd.read_parquet(labels[0]).iloc[:-1], broken, demos[0])
    with pytest.raises(ValueError, match=f"{broken}: no phase label for 1 frames"):
        DemoData(demos[:1], [broken])
    with pytest.raises(FileNotFoundError, match="missing.parquet"):
        DemoData(demos[:1], [tmp_path / "missing.parquet"])


def test_rows_stored_out_of_order_are_sorted_with_their_images(stores, tmp_path):
    store = read_store(stores[0][0])
    shuffled = store.frames.sample(frac=1.0, random_state=0).reset_index(drop=True)
    write_store(tmp_path / "shuffled", store.info, store.episodes, shuffled)
    data = DemoData([tmp_path / "shuffled"], load_images=True)
    reference = DemoData([stores[0][0]], load_images=True)
    assert torch.equal(data.images, reference.images) and torch.equal(data.action, reference.action)


def per_batch_frames(ds: FrameDataset, index: torch.Tensor) -> dict[str, torch.Tensor]:
    """`FrameDataset.frames` as it was computed batch by batch before the frame table:
    the table must give these batches bit for bit, so training results do not change."""
    d = ds.data
    episode = d.episode[index]
    start, stop = d.episode_start[episode], ds.episode_stop[episode]
    steps = index[:, None] + torch.arange(ds.horizon)[None, :]
    mask = steps < stop[:, None]
    steps = torch.minimum(steps, stop[:, None] - 1)
    future = torch.minimum(index + ds.horizon, stop - 1)
    return {
        "index": index,
        "state": d.state[index],
        "actions": d.action[steps],
        "action_mask": mask,
        "phi": ds.phi[index],
        "phase": d.phase[index],
        "tokens": ds.episode_tokens[episode],
        "progress": (index - start).float() / (stop - start - 1).clamp_min(1).float(),
        "first_index": start,
        "future_index": future,
        "future_progress": (future - start).float() / (stop - start - 1).clamp_min(1).float(),
        "images": d.images[index],
    }


def test_batches_are_the_per_batch_computation_bit_for_bit(stores):
    demos, labels = stores
    data = DemoData(demos, labels, load_images=True)
    for k, source in enumerate(data.sources):  # every decoded image is PIL's own decoding
        frames = read_store(demos[k]).frames.sort_values(["episode_index", "frame_index"])
        for camera, key in enumerate(("observation.images.agentview", "observation.images.wrist")):
            expected = np.stack([np.asarray(Image.open(io.BytesIO(b)).convert("RGB")) for b in frames[key]])
            np.testing.assert_array_equal(data.images[source.start : source.stop, camera].numpy(), expected)
    ds = PairDataset(data, WordTokenizer.build(data.instructions), horizon=4, max_tokens=8, t95=data.t95())
    everything = torch.arange(data.num_frames)  # every episode end, with its padded chunks
    shuffled = torch.randperm(data.num_frames, generator=torch.Generator().manual_seed(0))[:7]
    for index in (everything, shuffled, shuffled[:1]):
        got, want = ds.frames(index), per_batch_frames(ds, index)
        assert list(got) == list(want)
        for key in want:
            assert got[key].dtype == want[key].dtype and torch.equal(got[key], want[key]), key
    pair = ds.__getitems__([0, 5, 2])
    cur = ds.current[torch.tensor([0, 5, 2])]
    for key, value in per_batch_frames(ds, cur).items():
        assert torch.equal(pair["cur"][key], value) and torch.equal(
            pair["prev"][key], per_batch_frames(ds, cur - 1)[key]
        )
