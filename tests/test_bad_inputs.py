"""Values that cannot work are refused before any work, with the key or flag named: the config's
rules (finite numbers, ranges, rules across settings) at load, in the DAG as in every step, and
every command-line value and path by the same rules."""

import argparse
import copy
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

import pamae.evaluation.eval as pamae_eval
import pamae.training.train as pamae_train
from pamae.cli import main
from pamae.common.config import DEFAULT_CONFIG, ConfigError, validate_config

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def shipped() -> dict:
    return yaml.safe_load(DEFAULT_CONFIG.read_text())


def with_value(config: dict, key: str, value) -> dict:
    """A copy of `config` with the dotted `key` set to `value`."""
    changed = copy.deepcopy(config)
    *parents, last = key.split(".")
    node = changed
    for part in parents:
        node = node[part]
    node[last] = value
    return changed


def refused(config: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        validate_config(config)


# ----- the config: every float finite ------------------------------------------------------


@pytest.mark.parametrize(
    "key",
    [
        "scales.smoke.train.finetune.lr",
        "scales.cpu.train.pretrain.lr",
        "scales.smoke.train.grad_clip",
        "phase_labels.delta_g",
        "methods.pamae_pi0.lambda_route",
        "methods.pamae_pi0.upcycle_noise",
        "methods.pi0_noisy.action_noise",
        "videos.fps",
    ],
)
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_a_non_finite_number_is_refused_with_its_key(shipped, key, value):
    """The issue's probe: `lr: .nan` passed the schema (its bounds compare false against NaN)."""
    refused(with_value(shipped, key, value), rf"{key.replace('.', '[.]')}: {value} is not a finite number")


# ----- the config: ranges where the meaning has one -------------------------------------------


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("seed", -1, "seed: -1 is less than the minimum of 0"),
        ("eval_seed_start", -5, "eval_seed_start: -5 is less than the minimum of 0"),
        (
            "phase_labels.delta_g",
            1.0,
            "phase_labels.delta_g: 1.0 is greater than or equal to the maximum of 1",
        ),
        ("phase_labels.delta_c", 1.5, "phase_labels.delta_c: 1.5 is greater than the maximum of 1"),
        ("scales.smoke.data.randomization", 0, "randomization: 0 is less than or equal to the minimum of 0"),
        (
            "methods.pamae_pi0.prior_primary",
            1.0,
            "prior_primary: 1.0 is greater than or equal to the maximum",
        ),
        ("methods.pi0_labeled.stage1_fraction", 1.2, "stage1_fraction: 1.2 is greater than the maximum of 1"),
        ("scales.smoke.eval.trials", 0, "trials: 0 is less than the minimum of 1"),
        ("scales.smoke.train.finetune.lr", 0, "lr: 0 is less than or equal to the minimum of 0"),
    ],
)
def test_a_value_out_of_its_range_is_refused(shipped, key, value, message):
    refused(with_value(shipped, key, value), message)


# ----- the config: rules across settings, one test each ---------------------------------------


def test_top_k_must_not_exceed_the_experts(shipped):
    """The issue's probe: top_k 9 of 6 experts was found only when fine-tuning started."""
    refused(
        with_value(shipped, "methods.pamae_pi0.top_k", 9),
        r"methods\.pamae_pi0\.top_k: 9 is more than methods\.pamae_pi0\.experts = 6",
    )
    refused(
        with_value(shipped, "diagnostics.methods.pamae_pi0_privileged.top_k", 7),
        r"diagnostics\.methods\.pamae_pi0_privileged\.top_k: 7 is more than",
    )


def test_the_phase_priors_need_two_experts_per_phase(shipped):
    config = with_value(shipped, "methods.pamae_pi0.experts", 4)
    refused(
        with_value(config, "methods.pamae_pi0.top_k", 2), r"methods\.pamae_pi0\.experts: 4; .* at least 6"
    )


def test_the_secondary_prior_must_be_below_the_primary(shipped):
    refused(
        with_value(shipped, "methods.pamae_pi0.prior_secondary", 0.6),
        r"methods\.pamae_pi0\.prior_secondary: 0\.6 is not below methods\.pamae_pi0\.prior_primary = 0\.6",
    )


def test_the_prior_masses_must_leave_the_other_experts_a_share(shipped):
    config = with_value(shipped, "methods.pamae_pi0.prior_primary", 0.55)
    refused(
        with_value(config, "methods.pamae_pi0.prior_secondary", 0.45),
        r"methods\.pamae_pi0\.prior_primary \+ prior_secondary: 0\.55 \+ 0\.45 is not below 1",
    )


def test_the_primary_prior_must_be_the_argmax(shipped):
    config = with_value(shipped, "methods.pamae_pi0.prior_primary", 0.15)
    refused(  # the other 4 experts get (1 - 0.25) / 4 = 0.1875 each, more than the primary
        with_value(config, "methods.pamae_pi0.prior_secondary", 0.1),
        r"methods\.pamae_pi0\.prior_primary: 0\.15 is not above the other 4 experts' share 0\.1875",
    )


def test_the_batch_must_split_between_the_processes(shipped):
    refused(
        with_value(shipped, "scales.smoke.train.processes", 3),
        r"scales\.smoke\.train\.pretrain\.batch_size: 8 does not split evenly between "
        r"scales\.smoke\.train\.processes = 3",
    )


def test_validation_must_leave_episodes_to_train_on(shipped):
    refused(
        with_value(shipped, "scales.smoke.train.validation_episodes", 2),
        r"scales\.smoke\.train\.validation_episodes: 2 held out of scales\.smoke\.data\.demos_per_task = 2",
    )


def test_a_chunk_cannot_execute_more_actions_than_it_holds(shipped):
    refused(
        with_value(shipped, "scales.cpu.eval.execute", 20),
        r"scales\.cpu\.eval\.execute: 20 .* model_common\.horizon = 16",
    )


def test_the_widths_must_split_between_the_heads(shipped):
    refused(
        with_value(shipped, "scales.smoke.model.heads", 3),
        r"scales\.smoke\.model\.width: 32 is not divisible by scales\.smoke\.model\.heads = 3",
    )


def test_the_published_scale_must_be_a_scale(shipped):
    refused(with_value(shipped, "published_scale", "cpuu"), "published_scale: 'cpuu' is not a scale")


def test_every_problem_is_listed_at_once(shipped):
    config = with_value(shipped, "methods.pamae_pi0.top_k", 9)
    config = with_value(config, "scales.smoke.eval.execute", 17)
    with pytest.raises(ConfigError) as caught:
        validate_config(config)
    assert "top_k: 9" in str(caught.value) and "execute: 17" in str(caught.value)


# ----- the DAG: the same validator, before any job -------------------------------------------


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "methods: {pamae_pi0: {top_k: 9}}",
            "methods.pamae_pi0.top_k: 9 is more than methods.pamae_pi0.experts",
        ),
        (
            "scales: {smoke: {train: {finetune: {lr: .nan}}}}",
            "scales.smoke.train.finetune.lr: nan is not a finite",
        ),
    ],
)
def test_a_bad_config_fails_the_dry_run_with_the_key_named(tmp_path, override, message):
    """The issue's probes: with either, `snakemake -n` planned 85 jobs."""
    changed = tmp_path / "override.yaml"
    changed.write_text(override + "\n")
    command = [sys.executable, "-m", "snakemake", "--snakefile", str(REPO / "Snakefile"), "--directory"]
    command += [str(tmp_path), "--cores", "1", "--dry-run", "data", "--configfile", str(changed)]
    command += ["--config", "scale=smoke"]
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode != 0
    assert message in result.stdout + result.stderr


# ----- the command line: values by the config's rules ----------------------------------------


def parse_error(module, argv: list[str], capsys) -> str:
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    with pytest.raises(SystemExit):
        parser.parse_args(argv)
    return capsys.readouterr().err


def test_a_negative_seed_is_refused_by_train_and_eval(capsys):
    """The issue's probe: `--seed -1` ran and wrote rows with seed -1 and env seed 999999."""
    train = ["--method", "pi0", "--out", "o", "--demos", "d", "--seed", "-1"]
    assert "--seed: must be >= 0" in parse_error(pamae_train, train, capsys)
    evaluation = [
        "--policy",
        "p",
        "--method",
        "pi0",
        "--task",
        "lid_open",
        "--out",
        "e",
        "--routing-out",
        "r",
    ]
    assert "--seed: must be >= 0" in parse_error(pamae_eval, [*evaluation, "--seed", "-1"], capsys)


def eval_argv(tmp_path: Path, *extra: str) -> list[str]:
    policy = tmp_path / "model.pt"
    policy.write_bytes(b"")
    argv = ["eval", "--scale", "smoke", "--policy", str(policy), "--method", "pi0", "--task", "lid_open"]
    argv += [
        "--seed",
        "0",
        "--out",
        str(tmp_path / "e.parquet"),
        "--routing-out",
        str(tmp_path / "r.parquet"),
    ]
    return argv + list(extra)


@pytest.fixture
def no_rollouts(monkeypatch):
    """`pamae eval` with a stand-in pamae_pi0 checkpoint whose rollouts must never start."""
    import pamae.models.policy

    def loaded(path, **kwargs):
        return SimpleNamespace(method=SimpleNamespace(name="pamae_pi0"))

    def evaluate(*args, **kwargs):
        raise AssertionError("rollouts started")

    monkeypatch.setattr(pamae.models.policy, "load_policy", loaded)
    monkeypatch.setattr(pamae_eval, "evaluate", evaluate)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--trials", "0"], r"--trials must be positive, got 0 \(the range of scales\.smoke\.eval\.trials\)"),
        (["--randomization", "nan"], "--randomization must be a finite number, got nan"),
        (["--delta-c", "2"], r"--delta-c must be <= 1, got 2\.0 \(the range of phase_labels\.delta_c\)"),
        (["--execute", "17"], r"--execute 17: scales\.smoke\.eval\.execute: 17 .*horizon = 16"),
        (["--eval-seed-start", "0"], r"--eval-seed-start 0: .*scales\.smoke\.data \(env seeds 0\.\.5\)"),
        (
            ["--eval-seed-start", "400000", "--seed", "100000"],
            "--seed 100000: its trials' env seeds 500000..500000 overlap",
        ),
        (["--action-noise", "inf"], "--action-noise must be a finite number >= 0, got inf"),
        (["--action-noise", "nan"], "--action-noise must be a finite number >= 0, got nan"),
    ],
)
def test_eval_values_are_checked_like_the_config(tmp_path, capsys, no_rollouts, extra, message):
    assert main(eval_argv(tmp_path, *extra)) == 1
    assert re.search(message, capsys.readouterr().err, re.S)


def test_a_flag_is_held_to_the_rules_of_its_own_key_only(tmp_path, capsys):
    """`collect --episodes 1` is a fine collection, though validation_episodes (6 at the cpu
    scale) could not be held out of a split of 1 demo: a rule of another step's settings."""
    from pamae.common.config import load_config
    from pamae.common.settings import Setting, check_flags

    config = load_config(DEFAULT_CONFIG, "cpu")
    episodes = Setting("scale.data.demos_per_task", int, "")
    check_flags(config, {"--episodes": (episodes, 1)}, "config.yaml")
    validation = Setting("scale.train.validation_episodes", int, "")
    with pytest.raises(ConfigError, match="--holdout 60: scales.cpu.train.validation_episodes: 60 held out"):
        check_flags(config, {"--holdout": (validation, 60)}, "config.yaml")


def test_train_values_are_checked_like_the_config(tmp_path, capsys):
    for extra, message in (
        (["--threads", "0"], "--threads must be positive, got 0"),
        (["--holdout-episodes", "-1"], "--holdout-episodes must be >= 0, got -1"),
    ):
        argv = ["train", "--scale", "smoke", "--stage", "pretrain", "--method", "pi0", *extra]
        assert main([*argv, "--out", str(tmp_path / "out"), "--demos", str(tmp_path)]) == 1
        assert re.search(message, capsys.readouterr().err)
        assert not (tmp_path / "out").exists()


# ----- the command line: paths of the right kind ---------------------------------------------


def train_argv(tmp_path: Path, **paths) -> list[str]:
    """`pamae train --stage finetune` with stores, labels and init of the right kind, except
    those given in `paths` (flag name -> path)."""
    stores = [tmp_path / "store0", tmp_path / "store1"]
    for store in stores:
        store.mkdir(exist_ok=True)
    labels = [tmp_path / "l0.parquet", tmp_path / "l1.parquet"]
    for label in labels:
        label.write_bytes(b"")
    (tmp_path / "model.pt").write_bytes(b"")
    given = {"demos": stores, "labels": labels, "init": [tmp_path / "model.pt"], "out": [tmp_path / "run"]}
    given.update({flag: [path] * len(given[flag]) for flag, path in paths.items()})
    argv = ["train", "--scale", "smoke", "--method", "pamae_pi0"]
    for flag, values in given.items():
        argv += [f"--{flag}", *map(str, values)]
    return argv


@pytest.mark.parametrize(
    ("flag", "kind", "message"),
    [
        ("labels", "dir", "--labels {path}: is a folder; expected a file"),
        ("init", "dir", "--init {path}: is a folder; expected a file"),
        ("demos", "file", "--demos {path}: is a file; expected a folder"),
        ("demos", "missing", "--demos {path} does not exist"),
        ("out", "file", "--out {path}: is a file; expected a run folder"),
    ],
)
def test_train_paths_of_the_wrong_kind_are_named(tmp_path, capsys, flag, kind, message):
    """The issue's probe: `--labels DIR` gave a raw IsADirectoryError, a folder where a file is
    expected was reported as "does not exist"."""
    path = tmp_path / f"given_{kind}"
    if kind == "dir":
        path.mkdir()
    elif kind == "file":
        path.write_text("x")
    assert main(train_argv(tmp_path, **{flag: path})) == 1
    assert f"pamae train: error: {message.format(path=path)}" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_eval_paths_of_the_wrong_kind_are_named_before_any_rollout(tmp_path, capsys, no_rollouts):
    folder = tmp_path / "folder"
    folder.mkdir()
    argv = eval_argv(tmp_path)
    policy = argv.index("--policy") + 1
    assert main([*argv[:policy], str(folder), *argv[policy + 1 :]]) == 1
    assert f"--policy {folder}: is a folder; expected a file" in capsys.readouterr().err
    assert main([*eval_argv(tmp_path), "--out", str(folder), "--overwrite"]) == 1
    assert f"--out {folder}: is a folder; expected a file to write" in capsys.readouterr().err


# ----- the rows' method name -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("method", "extra"),
    [
        ("pi0_labeled", ["--action-noise", "1e-12"]),  # the probe: rows written as pi0_labeled
        ("pi0_labeled", ["--force-experts", "0,1,2"]),
        ("pi0_noisy", []),  # a control of pi0
        ("pi0", []),
    ],
)
def test_rows_are_never_written_under_another_methods_name(tmp_path, capsys, no_rollouts, method, extra):
    argv = eval_argv(tmp_path, *extra)
    argv[argv.index("--method") + 1] = method
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert f"--method {method}: " in err and "is a pamae_pi0 checkpoint" in err
    assert not (tmp_path / "e.parquet").exists()


def test_a_name_of_no_method_needs_a_variant(tmp_path, capsys, no_rollouts):
    argv = eval_argv(tmp_path)
    argv[argv.index("--method") + 1] = "pamae_pi0_pinned"
    assert main(argv) == 1
    assert "only a variant (--action-noise, --force-experts)" in capsys.readouterr().err
    with pytest.raises(AssertionError, match="rollouts started"):  # a variant may take the name
        main([*argv, "--force-experts", "0,1,2"])
