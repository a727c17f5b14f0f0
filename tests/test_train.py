"""`pamae train`: pretrain / fine-tune runs, checkpoints, resume, context cache, errors."""

import csv
import errno
import re

import numpy as np
import pytest
import torch
import yaml
from _policy_data import make_stores, run_train, tiny_config

import pamae.data.dataset as dataset_module
import pamae.training.loop as loop
import pamae.training.train
from pamae.common.config import load_config
from pamae.data.dataset import DemoData, FrameDataset, PairDataset
from pamae.models.checkpoint import CheckpointError, load_checkpoint, model_from_checkpoint
from pamae.models.methods import MethodConfig
from pamae.models.model_config import STATE_DIM, ModelConfig
from pamae.models.policy import load_policy
from pamae.models.vla import VLA, load_pretrained
from pamae.training.context import ContextCache, LiveContext, compute_contexts
from pamae.training.objective import draw_noise, finetune_loss, pretrain_loss
from pamae.training.setup import parameter_groups

torch.set_num_threads(1)
run = run_train


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    demos, labels = make_stores(root, count=2, image_size=32)
    config = tiny_config(root / "config.yaml")
    run(config, "pretrain", "pi0", root / "pre0", demos)
    run(config, "pretrain", "pi05", root / "pre05", demos)
    frozen = tiny_config(root / "frozen.yaml", backbone="frozen")  # the frozen-backbone diagnostic
    return {"root": root, "demos": demos, "labels": labels, "config": config, "frozen": frozen}


def finetune(world, method, out, *extra, config=None):
    backbone = "pre05" if method.endswith("pi05") else "pre0"
    init = world["root"] / backbone / "model.pt"
    config = config or world["config"]
    run(config, "finetune", method, out, world["demos"], world["labels"], init, *extra)


def frozen_run(world, method):
    """root/ft_METHOD: a finished frozen-backbone fine-tune, made here when no test made it yet."""
    out = world["root"] / f"ft_{method}"
    if not (out / "model.pt").exists():
        finetune(world, method, out, "--overwrite", config=world["frozen"])
    return out


def weights(path):
    return torch.load(path, weights_only=True)["model"]


def assert_same_weights(a, b, atol=0.0):
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], atol=atol, rtol=0, msg=key)


def test_pretrain_outputs(world):
    out = world["root"] / "pre0"
    ckpt = load_checkpoint(out / "model.pt")
    assert ckpt["stage"] == "pretrain" and ckpt["step"] == 6 and ckpt["method"]["kind"] == "dense"
    assert (
        ckpt["normalizer"]["mode"] == "zscore" and ckpt["vocab"][:2] == ["<pad>", "<unk>"] and ckpt["t95"] > 0
    )
    assert load_checkpoint(world["root"] / "pre05" / "model.pt")["normalizer"]["mode"] == "quantile"
    assert len(list((out / "context_cache").glob("context-*.pt"))) == 2
    rows = list(csv.DictReader((out / "losses.csv").open()))
    assert [int(r["step"]) for r in rows] == list(range(6)) and all(float(r["fm"]) > 0 for r in rows)
    assert (out / "config.yaml").exists() and (out / "last.pt").exists()
    actions, routing = load_policy(out / "model.pt").predict_chunk(observation(), {"t": 0})
    assert actions.shape == (16, 7) and routing is None


def observation():
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (2, 32, 32, 3), dtype=np.uint8)
    state = rng.normal(size=STATE_DIM)
    return {
        "agentview": images[0],
        "wrist": images[1],
        "state": state,
        "instruction": "put the red cube in the bin",
    }


TERMS = {
    "pi0": [],
    "pi0_labeled": ["phase"],
    "progressvla": ["progress", "forward"],
    "pamae_pi0": ["phase", "route", "smooth", "lb"],
    "pi05": [],
    "pamae_pi05": ["phase", "route", "smooth", "lb"],
}


@pytest.mark.parametrize("method", list(TERMS))
def test_frozen_backbone_finetune_of_each_method_reads_the_pretrain_cache(world, method, monkeypatch):
    def no_decoding(*args, **kwargs):
        raise AssertionError("fine-tuning decoded images although the pretraining cache exists")

    monkeypatch.setattr(dataset_module, "decode_images", no_decoding)
    out = world["root"] / f"ft_{method}"
    finetune(world, method, out, config=world["frozen"])
    rows = list(csv.DictReader((out / "losses.csv").open()))
    assert len(rows) == 6
    for term in ["fm", *TERMS[method]]:
        assert all(r[term] != "" for r in rows), term
    ckpt = load_checkpoint(out / "model.pt")
    assert ckpt["stage"] == "finetune" and ckpt["method"]["name"] == method
    init = load_checkpoint(world["root"] / ("pre05" if method.endswith("pi05") else "pre0") / "model.pt")
    for key, value in ckpt["model"].items():  # the backbone stayed frozen
        if key.startswith("backbone."):
            assert torch.equal(value, init["model"][key]), key
    policy = load_policy(out / "model.pt")
    policy.reset(1)
    actions, routing = policy.predict_chunk(observation(), {"t": 0})
    assert actions.shape == (16, 7)
    assert (routing is not None) == method.startswith("pamae")


def killed_after_first_checkpoint(monkeypatch, command) -> None:
    """Run `command` with pamae.training.train dying (KeyboardInterrupt) right after its first checkpoint."""
    real_save = loop.save_checkpoint

    def save_then_die(path, payload):
        real_save(path, payload)
        raise KeyboardInterrupt("killed after the first checkpoint")

    monkeypatch.setattr(loop, "save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        command()
    monkeypatch.setattr(loop, "save_checkpoint", real_save)


@pytest.mark.parametrize("stage", ["pretrain", "finetune"])
def test_resume_reaches_the_uninterrupted_weights(world, stage, monkeypatch):
    root = world["root"]
    method = "pi0" if stage == "pretrain" else "pamae_pi0"

    def go(out, *extra):
        if stage == "pretrain":
            run(world["config"], "pretrain", method, out, world["demos"], None, None, *extra)
        else:
            finetune(world, method, out, *extra)

    go(root / f"{stage}_full")
    killed_after_first_checkpoint(monkeypatch, lambda: go(root / f"{stage}_killed"))
    assert load_checkpoint(root / f"{stage}_killed" / "last.pt")["step"] == 3
    assert not (root / f"{stage}_killed" / "model.pt").exists()
    go(root / f"{stage}_killed", "--resume")
    assert_same_weights(
        weights(root / f"{stage}_full" / "model.pt"), weights(root / f"{stage}_killed" / "model.pt")
    )
    for log in ("losses.csv", "validation.csv"):
        full = (root / f"{stage}_full" / log).read_text()
        assert (root / f"{stage}_killed" / log).read_text() == full, log
    if stage == "pretrain":  # and the same command twice gives the same numbers
        assert_same_weights(weights(root / "pre0" / "model.pt"), weights(root / f"{stage}_full" / "model.pt"))


def test_cached_and_live_context_agree(world):
    root = world["root"]
    init = load_checkpoint(root / "pre0" / "model.pt")
    model, normalizer, tokenizer = model_from_checkpoint(init)
    model.freeze_backbone()
    data = DemoData(world["demos"], world["labels"], load_images=True)
    ds = PairDataset(data, tokenizer, model.cfg.horizon, model.cfg.max_tokens, data.t95())
    live = LiveContext(model, ds, normalizer)
    cache = compute_contexts(live, 0, data.num_frames, batch_size=7)
    index = torch.tensor([5, 0, 17, 3])
    for a, b in zip(cache(index), live(index), strict=True):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=0)
    frozen_run(world, "pamae_pi0")
    finetune(world, "pamae_pi0", root / "live", "--live-context", config=world["frozen"])
    assert_same_weights(
        weights(root / "ft_pamae_pi0" / "model.pt"), weights(root / "live" / "model.pt"), atol=1e-5
    )


def test_existing_out_is_refused_unless_asked(world):
    out = world["root"] / "pre0"
    with pytest.raises(FileExistsError, match="--resume.*--overwrite"):
        run(world["config"], "pretrain", "pi0", out, world["demos"])
    run(world["config"], "pretrain", "pi0", out, world["demos"], None, None, "--resume")  # complete: no-op
    copy = world["root"] / "again"
    copy.mkdir()
    (copy / "notes.txt").write_text("x")
    with pytest.raises(ValueError, match="refuses to replace .*again: it is not a training run"):
        finetune(world, "pi0", copy, "--overwrite")
    assert (copy / "notes.txt").read_text() == "x"  # nothing of the user's was touched
    (copy / "losses.csv").write_text("step\n")  # now it looks like a run: replaced once done
    finetune(world, "pi0", copy, "--overwrite")
    assert not (copy / "notes.txt").exists() and (copy / "model.pt").exists()
    assert not (world["root"] / ".again.partial").exists()


def test_non_finite_loss_stops_and_keeps_the_last_checkpoint(world, monkeypatch):
    calls = {"n": 0}
    real = loop.finetune_loss

    def nan_at_step_four(*args, **kwargs):
        loss, terms = real(*args, **kwargs)
        calls["n"] += 1
        return (loss * float("nan"), terms) if calls["n"] == 5 else (loss, terms)

    monkeypatch.setattr(loop, "finetune_loss", nan_at_step_four)
    out = world["root"] / "nan"
    with pytest.raises(FloatingPointError, match="non-finite loss at step 4.*last.pt.*step 3"):
        finetune(world, "pamae_pi0", out)
    assert load_checkpoint(out / "last.pt")["step"] == 3 and not (out / "model.pt").exists()


def test_argument_errors_name_the_culprit(world):
    root, demos, labels, config = world["root"], world["demos"], world["labels"], world["config"]
    init = root / "pre0" / "model.pt"
    with pytest.raises(KeyError, match="methods.nope"):
        run(config, "finetune", "nope", root / "e1", demos, labels, init)
    with pytest.raises(ValueError, match="pretraining takes a backbone"):
        run(config, "pretrain", "pamae_pi0", root / "e2", demos)
    with pytest.raises(ValueError, match="needs --init"):
        run(config, "finetune", "pamae_pi0", root / "e3", demos, labels)
    with pytest.raises(ValueError, match="--labels: got 1 files for 2"):
        run(config, "finetune", "pamae_pi0", root / "e4", demos, labels[:1], init)
    with pytest.raises(ValueError, match="backbone 'pi0', but methods.pamae_pi05.backbone is 'pi05'"):
        run(config, "finetune", "pamae_pi05", root / "e5", demos, labels, init)
    with pytest.raises(ValueError, match="expected a pretraining checkpoint"):
        run(config, "finetune", "pi0", root / "e6", demos, labels, frozen_run(world, "pi0") / "model.pt")
    with pytest.raises(ValueError, match="pi0_noisy is a positive control of 'pi0': it is never trained"):
        run(config, "finetune", "pi0_noisy", root / "e7", demos, labels, init)
    with pytest.raises(ValueError, match="--holdout-episodes must be >= 0"):
        run(config, "pretrain", "pi0", root / "e8", demos, None, None, "--holdout-episodes", "-1")
    with pytest.raises(ValueError, match="too few to hold out 3"):
        run(config, "pretrain", "pi0", root / "e9", demos, None, None, "--holdout-episodes", "3")
    assert not any((root / f"e{i}").exists() for i in range(1, 8))


@pytest.mark.parametrize("method", ["pretrain", "pamae_pi0"])
def test_steps_reduce_the_loss_on_a_fixed_batch(world, method):
    init = load_checkpoint(world["root"] / "pre0" / "model.pt")
    model, normalizer, tokenizer = model_from_checkpoint(init)
    data = DemoData(world["demos"], world["labels"], load_images=True)
    if method == "pretrain":
        ds = FrameDataset(data, tokenizer, model.cfg.horizon, model.cfg.max_tokens, data.t95())
        batch = ds.__getitems__(list(range(0, 40, 5)))

        def loss_fn(g):
            return pretrain_loss(model, batch, normalizer, *draw_noise(8, model.cfg.horizon, 7, g))[0]
    else:
        meth = MethodConfig.from_config(load_config(world["config"]), method)
        model = VLA(meth, model.cfg, len(tokenizer))
        load_pretrained(model, init["model"], torch.Generator().manual_seed(0))
        model.freeze_backbone()
        ds = PairDataset(data, tokenizer, model.cfg.horizon, model.cfg.max_tokens, data.t95())
        contexts = compute_contexts(LiveContext(model, ds, normalizer), 0, data.num_frames)
        batch = ds.__getitems__(list(range(0, 40, 5)))

        def loss_fn(g):
            weights, noise = meth.loss_weights(50, 100), draw_noise(8, model.cfg.horizon, 7, g)
            return finetune_loss(model, batch, contexts, normalizer, weights, *noise)[0]

    model.train()
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    losses = []
    for _ in range(30):
        loss = loss_fn(torch.Generator().manual_seed(0))
        losses.append(loss.item())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert losses[-1] < 0.7 * losses[0]


def test_new_heads_get_their_own_learning_rate(world):
    init = load_checkpoint(world["root"] / "pre0" / "model.pt")
    method = MethodConfig.from_config(load_config(world["config"]), "pamae_pi0")
    model = VLA(method, ModelConfig.from_dict(init["model_config"]), len(init["vocab"]))
    model.freeze_backbone()
    pretrained, heads = parameter_groups(model, 1e-4, 1e-3)
    named = {id(p): n for n, p in model.named_parameters()}
    assert heads["lr"] == 1e-3 and pretrained["lr"] == 1e-4
    assert {named[id(p)].split(".")[1] for p in heads["params"]} == {"router", "phase_head"}
    assert all(named[id(p)].startswith("action.") for p in pretrained["params"])  # backbone frozen
    total = len(pretrained["params"]) + len(heads["params"])
    assert total == sum(p.requires_grad for p in model.parameters())


def test_cache_rows_are_those_of_plain_indexing():
    """ContextCache gathers with index_select: the rows, repeats included, are bitwise
    those of context[index]."""
    g = torch.Generator().manual_seed(0)
    cache = ContextCache(torch.randn(50, 6, 8, generator=g), torch.rand(50, 6, generator=g) > 0.3)
    index = torch.tensor([49, 0, 7, 7, 13])
    context, mask = cache(index)
    assert torch.equal(context, cache.context[index]) and torch.equal(mask, cache.mask[index])
    assert context.is_contiguous() and mask.dtype == torch.bool


def changed_config(world, name, **pretrain):
    """A copy of the test config whose smoke pretraining block is updated with `pretrain`."""
    config = yaml.safe_load(world["config"].read_text())
    config["scales"]["smoke"]["train"]["pretrain"].update(pretrain)
    path = world["root"] / name
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def test_resume_refuses_a_run_with_other_settings_naming_them(world):
    out = world["root"] / "until3"
    run(world["config"], "pretrain", "pi0", out, world["demos"], None, None, "--until", "3")
    assert load_checkpoint(out / "last.pt")["step"] == 3 and not (out / "model.pt").exists()
    other = changed_config(world, "lr.yaml", lr=5e-4, batch_size=2)
    with pytest.raises(CheckpointError, match=r"settings differ in train\.batch_size, train\.lr"):
        run(other, "pretrain", "pi0", out, world["demos"], None, None, "--resume")
    with pytest.raises(CheckpointError, match=r"settings differ in demos"):
        run(world["config"], "pretrain", "pi0", out, world["demos"][::-1], None, None, "--resume")
    run(world["config"], "pretrain", "pi0", out, world["demos"], None, None, "--resume")
    assert_same_weights(weights(world["root"] / "pre0" / "model.pt"), weights(out / "model.pt"))


def test_a_work_dir_run_resumes_after_a_kill_and_only_then_fills_out(world, monkeypatch, capsys):
    root = world["root"]
    out, work = root / "wd_out", root / "wd_work"

    def pretrain(config, *extra):
        run(config, "pretrain", "pi0", out, world["demos"], None, None, "--work-dir", str(work), *extra)

    killed_after_first_checkpoint(monkeypatch, lambda: pretrain(world["config"]))
    assert not out.exists() and load_checkpoint(work / "last.pt")["step"] == 3
    pretrain(world["config"])
    assert not work.exists() and (out / "context_cache").is_dir()
    assert_same_weights(weights(root / "pre0" / "model.pt"), weights(out / "model.pt"))
    assert (out / "losses.csv").read_text() == (root / "pre0" / "losses.csv").read_text()
    # a killed run of other settings is started over, not resumed
    killed_after_first_checkpoint(monkeypatch, lambda: pretrain(world["config"], "--overwrite"))
    assert (out / "model.pt").exists()  # the finished run is untouched by the killed one
    other = changed_config(world, "steps.yaml", steps=4)
    with pytest.raises(FileExistsError, match="--overwrite"):
        pretrain(other)
    pretrain(other, "--overwrite")
    assert "settings differ in train.steps; starting over" in capsys.readouterr().err
    assert load_checkpoint(out / "model.pt")["step"] == 4 and not work.exists()


def test_an_input_error_leaves_no_out_and_overwrite_keeps_inputs_safe(world):
    root = world["root"]
    out = root / "bad_input"
    (root / "nowhere").mkdir()  # a folder, but no store
    with pytest.raises(Exception, match="store .*nowhere: meta/info.json is missing"):
        run(world["config"], "pretrain", "pi0", out, [root / "nowhere"])
    assert not out.exists()  # so a plain rerun is not told "already exists"
    init = root / "pre0" / "model.pt"
    with pytest.raises(ValueError, match="holds the labels of the store"):  # found while loading the data
        run(world["config"], "finetune", "pi0", out, world["demos"], world["labels"][::-1], init)
    assert not out.exists()
    finished = root / "ft_guarded"  # a finished run, replaced only by a run that gets to its end
    finetune(world, "pi0", finished)
    before = {path: path.read_bytes() for path in finished.rglob("*") if path.is_file()}
    with pytest.raises(ValueError, match="holds the labels of the store"):
        run(
            world["config"],
            "finetune",
            "pi0",
            finished,
            world["demos"],
            world["labels"][::-1],
            init,
            "--overwrite",
        )
    assert {path: path.read_bytes() for path in finished.rglob("*") if path.is_file()} == before
    assert not (root / ".ft_guarded.partial").exists()
    inside = root / "holds_init"
    run(world["config"], "pretrain", "pi0", inside, world["demos"])
    with pytest.raises(ValueError, match="refuses to replace .*holds_init: it holds .*model.pt, an input"):
        run(
            world["config"],
            "finetune",
            "pi0",
            inside,
            world["demos"],
            world["labels"],
            inside / "model.pt",
            "--overwrite",
        )
    assert (inside / "model.pt").exists()


def disk_full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def torch_writer_failure(*args, **kwargs):  # what torch.save raises on a full disk
    raise RuntimeError("[enforce fail at inline_container.cc:672] unexpected pos 281152 vs 281040")


@pytest.mark.parametrize(
    ("save", "reported"),
    [
        (disk_full, r"\[Errno 28 ENOSPC\] No space left on device"),
        (torch_writer_failure, r"RuntimeError: \[enforce fail.*\(no errno given\)"),
    ],
)
def test_a_failed_checkpoint_write_is_reported_and_leaves_no_run(world, monkeypatch, save, reported):
    """The issue's probe: a full disk gave torch's "unexpected pos" and left a folder of config,
    losses and validation with no checkpoint, which --overwrite and --resume took for a run."""
    monkeypatch.setattr(torch, "save", save)
    out = world["root"] / "full"
    with pytest.raises(OSError, match=f"could not write {out / 'last.pt'}: {reported}") as caught:
        run(world["config"], "pretrain", "pi0", out, world["demos"])
    assert re.search(r"; \d+(\.\d)? [KMGT]?B free of .* on the file system of /", str(caught.value))
    assert f"no checkpoint had been written: {out} was removed" in caught.value.__notes__
    assert not out.exists()
    finished = world["root"] / "pre0"  # an --overwrite that fails leaves the old run and no .partial
    before = {path: path.read_bytes() for path in finished.rglob("*") if path.is_file()}
    with pytest.raises(OSError, match="could not write"):
        run(world["config"], "pretrain", "pi0", finished, world["demos"], None, None, "--overwrite")
    assert {path: path.read_bytes() for path in finished.rglob("*") if path.is_file()} == before
    assert not (world["root"] / ".pre0.partial").exists()


def test_a_nan_learning_rate_stops_and_says_no_checkpoint_exists(world, monkeypatch):
    """The schema refuses `lr: .nan` (tests/test_bad_inputs.py); set past it, the loss turns NaN
    at step 1, before any checkpoint. The message said "last.pt (step 0) is untouched"."""
    resolve = pamae.training.train.resolve

    def nan_lr(args):
        config, scale, method, train = resolve(args)
        return config, scale, method, {**train, "lr": float("nan")}

    monkeypatch.setattr(pamae.training.train, "resolve", nan_lr)
    out = world["root"] / "nan_lr"
    with pytest.raises(
        FloatingPointError, match="non-finite loss at step 1 .*No checkpoint had been written yet"
    ) as caught:
        run(world["config"], "pretrain", "pi0", out, world["demos"])
    assert "last.pt" not in str(caught.value)
    assert f"no checkpoint had been written: {out} was removed" in caught.value.__notes__
    assert not out.exists()
