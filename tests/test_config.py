"""Config validation: unknown keys, wrong types and unknown scales stop with the key named."""

import copy
import subprocess
import sys

import pytest
import yaml

from pamae.common.config import DEFAULT_CONFIG, ConfigError, load_config, scale_settings, validate_config


@pytest.fixture(scope="module")
def config() -> dict:
    return yaml.safe_load(DEFAULT_CONFIG.read_text())


def test_shipped_config_is_valid_for_every_scale(config):
    for scale in config["scales"]:
        loaded = load_config(DEFAULT_CONFIG, scale)
        assert loaded["scale"] == scale
        assert scale_settings(loaded)["data"]["demos_per_task"] >= 1


def test_unknown_top_level_key_is_named(config):
    bad = copy.deepcopy(config)
    bad["lerning_rate"] = 1
    with pytest.raises(ConfigError, match="'lerning_rate' was unexpected"):
        validate_config(bad)


def test_unknown_nested_key_is_named_with_its_path(config):
    bad = copy.deepcopy(config)
    bad["scales"]["cpu"]["data"]["demo_per_task"] = 3
    with pytest.raises(ConfigError, match=r"scales\.cpu\.data: .*'demo_per_task' was unexpected"):
        validate_config(bad)


def test_wrong_type_is_named_with_its_path(config):
    bad = copy.deepcopy(config)
    bad["scales"]["smoke"]["data"]["image_size"] = "big"
    with pytest.raises(ConfigError, match=r"scales\.smoke\.data\.image_size: 'big' is not of type 'integer'"):
        validate_config(bad)


def test_unknown_scale_lists_the_defined_ones(config):
    bad = copy.deepcopy(config)
    bad["scale"] = "laptop"
    with pytest.raises(ConfigError, match="unknown scale 'laptop'; defined scales: smoke, cpu, paper"):
        validate_config(bad)


def test_unknown_task_is_rejected(config):
    bad = copy.deepcopy(config)
    bad["tasks"] = ["table_cleaning", "dish_washing"]
    with pytest.raises(ConfigError, match=r"tasks\.1: 'dish_washing' is not one of"):
        validate_config(bad)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml does not exist"):
        load_config(tmp_path / "nope.yaml")


def test_positive_control_reuses_a_trained_method(config):
    from pamae.common.controls import action_noise, policy_method, trained_methods

    entry = config["methods"]["pi0_noisy"]
    assert entry["kind"] == "control" and entry["of"] == "pi0" and entry["action_noise"] > 0
    assert "pi0_noisy" not in trained_methods(config) and "pi0" in trained_methods(config)
    assert policy_method(config, "pi0_noisy") == "pi0" and policy_method(config, "pamae_pi0") == "pamae_pi0"
    assert action_noise(config, "pi0_noisy") == entry["action_noise"] and action_noise(config, "pi0") == 0.0


def test_control_of_must_name_a_trained_method(config):
    bad = copy.deepcopy(config)
    bad["methods"]["pi0_noisy"]["of"] = "pi1"
    with pytest.raises(ConfigError, match=r"methods\.pi0_noisy\.of: 'pi1' is not a trained method"):
        validate_config(bad)
    bad["methods"]["pi0_noisier"] = {"kind": "control", "of": "pi0_noisy", "action_noise": 0.5}
    bad["methods"]["pi0_noisy"]["of"] = "pi0"
    with pytest.raises(ConfigError, match=r"methods\.pi0_noisier\.of: 'pi0_noisy' is not a trained method"):
        validate_config(bad)


def test_control_keys_are_checked(config):
    bad = copy.deepcopy(config)
    del bad["methods"]["pi0_noisy"]["action_noise"]
    with pytest.raises(ConfigError, match=r"methods\.pi0_noisy: 'action_noise' is a required property"):
        validate_config(bad)
    bad["methods"]["pi0_noisy"]["action_noise"] = -0.1
    with pytest.raises(
        ConfigError, match=r"methods\.pi0_noisy\.action_noise: -0\.1 is less than the minimum"
    ):
        validate_config(bad)
    bad = copy.deepcopy(config)
    bad["methods"]["pi0"]["action_noise"] = 0.1  # noise belongs to a control only
    with pytest.raises(ConfigError, match=r"methods\.pi0: 'action_noise' should not be valid"):
        validate_config(bad)
    bad = copy.deepcopy(config)
    bad["methods"]["pi0_noisy"]["backbone"] = "pi0"  # a control has no training keys: `of` decides
    with pytest.raises(ConfigError, match=r"methods\.pi0_noisy: 'backbone' is not one of"):
        validate_config(bad)
    bad = copy.deepcopy(config)
    del bad["methods"]["pi0"]["backbone"]  # a trained method still needs its backbone
    with pytest.raises(ConfigError, match=r"methods\.pi0: 'backbone' is a required property"):
        validate_config(bad)


def test_overlapping_seed_ranges_are_refused(tmp_path):
    config = yaml.safe_load(DEFAULT_CONFIG.read_text())
    config["scales"]["cpu"]["data"]["max_attempts_factor"] = 2  # 60 demos: env seeds 0..119
    config["scales"]["cpu"]["data"]["pretrain"]["demo_seed_start"] = 100  # inside the demos' 0..119
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config))
    with pytest.raises(
        ConfigError, match=r"scales.cpu.data \(env seeds 0..119\) and scales.cpu.data.pretrain"
    ):
        load_config(path)
    config["scales"]["cpu"]["data"]["pretrain"]["demo_seed_start"] = 500000
    config["eval_seed_start"] = 500010
    path.write_text(yaml.safe_dump(config))
    with pytest.raises(ConfigError, match="eval_seed_start .* overlap"):
        load_config(path)


def test_layouts_seeds_must_miss_the_trials_and_demos(tmp_path):
    """A layout is the first frame of an episode seed: one that is a trial state would show the
    grounding head the evaluation scene."""
    config = yaml.safe_load(DEFAULT_CONFIG.read_text())
    path = tmp_path / "config.yaml"
    trials = config["eval_seed_start"]
    config["scales"]["cpu"]["data"]["layouts"] = {"count": 1000, "seed_start": trials - 10}
    path.write_text(yaml.safe_dump(config))
    with pytest.raises(
        ConfigError,
        match=rf"eval_seed_start \(env seeds {trials}..{trials + 99}\) and scales.cpu.data.layouts \(env"
        rf" seeds {trials - 10}..{trials + 989}\) overlap",
    ):
        load_config(path)
    config["scales"]["cpu"]["data"]["layouts"] = {"count": 1000, "seed_start": 300000}
    config["scales"]["cpu"]["data"]["pretrain"]["layouts"] = {"count": 10, "seed_start": 500000}
    path.write_text(yaml.safe_dump(config))
    with pytest.raises(
        ConfigError, match=r"scales.cpu.data.pretrain \(env seeds .*\) and scales.cpu.data.pretrain.layouts"
    ):
        load_config(path)


# ----- defaults and the settings of a step ----------------------------------------------------


def write(tmp_path, config: dict, name: str = "study.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def test_validation_fills_in_the_schemas_defaults(config):
    bare = copy.deepcopy(config)
    del bare["videos"], bare["scales"]["smoke"]["device"], bare["scales"]["smoke"]["data"]["randomization"]
    validate_config(bare)
    smoke = bare["scales"]["smoke"]
    assert smoke["data"]["randomization"] == 1.0 and smoke["device"] == "auto"
    assert smoke["train"]["processes"] == 1 and smoke["train"]["finetune"]["action_init"] == "pretrained"
    assert smoke["eval"]["batch"] is None and bare["scales"]["paper"]["resources"]["default"]
    assert bare["videos"] == {"methods": [], "size": 128, "fps": 20.0}
    assert config["videos"]["methods"] and "processes" not in config["scales"]["smoke"]["train"]  # a copy


def test_every_step_takes_config_and_scale():
    import argparse
    import importlib

    from pamae.cli import COMMANDS

    for name, (module, _) in COMMANDS.items():
        parser = argparse.ArgumentParser()
        importlib.import_module(module).add_arguments(parser)
        options = {option for action in parser._actions for option in action.option_strings}
        assert {"--config", "--scale"} <= options, name


@pytest.fixture
def checked(monkeypatch):
    """`pamae check-expert` with its expert run replaced: the randomization it was given."""
    import pamae.tasks.check

    given = []

    def check_expert(task_id, seeds, start, randomization):
        given.append(randomization)
        return {"task": task_id, "seeds": seeds, "successes": 0, "success_rate": 0.0, "mean_length": 0.0,
                "max_length": 0, "mujoco_warnings": 0, "failures": [], "steps_per_s": 0.0}  # fmt: skip

    monkeypatch.setattr(pamae.tasks.check, "check_expert", check_expert)
    return given


def test_a_step_reads_the_config_and_a_flag_overrides_it(config, tmp_path, checked):
    from pamae.cli import main

    study = copy.deepcopy(config)
    study["scales"]["cpu"]["data"]["randomization"] = 0.25
    path = write(tmp_path, study)
    argv = ["check-expert", "--config", str(path), "--task", "lid_open", "--seeds", "1"]
    assert main([*argv, "--scale", "cpu"]) == 0
    assert main(argv) == 0  # --scale defaults to the config's own `scale:` (cpu)
    assert main([*argv, "--scale", "smoke"]) == 0  # no randomization there: the schema's default
    assert main([*argv, "--scale", "cpu", "--randomization", "0.5"]) == 0
    assert checked == [0.25, 0.25, 1.0, 0.5]


def test_an_unknown_or_missing_scale_names_the_file_and_the_key(config, tmp_path, checked, capsys):
    from pamae.cli import main

    path = write(tmp_path, config)
    assert main(["check-expert", "--config", str(path), "--scale", "laptop", "--task", "lid_open"]) == 1
    err = capsys.readouterr().err
    assert f"{path}: scale: unknown scale 'laptop'; defined scales: smoke, cpu, paper" in err
    unscaled = copy.deepcopy(config)
    del unscaled["scale"]
    path = write(tmp_path, unscaled, "unscaled.yaml")
    assert main(["check-expert", "--config", str(path), "--task", "lid_open"]) == 1
    err = capsys.readouterr().err
    assert f"{path}: scale: not set; pass --scale NAME (defined scales: smoke, cpu, paper)" in err
    assert checked == []


def test_collect_reads_its_split_and_names_a_missing_one(config, tmp_path, monkeypatch, capsys):
    import pamae.data.collect
    from pamae.cli import main

    calls = []
    kept = {"expert": {"successes": 1, "attempts": 1}}
    monkeypatch.setattr(pamae.data.collect, "collect", lambda *args, **kw: calls.append((args, kw)) or kept)
    config = copy.deepcopy(config)
    path = write(tmp_path, config)
    argv = ["collect", "--config", str(path), "--scale", "cpu", "--task", "lid_open"]
    argv += ["--out", str(tmp_path / "demos")]
    for extra in ([], ["--split", "pretrain"], ["--split", "pretrain", "--episodes", "3"]):
        assert main([*argv, *extra]) == 0
    data = config["scales"]["cpu"]["data"]
    factor = data["max_attempts_factor"]
    (first, demos), (second, pretrain), (third, fewer) = calls
    assert first[1:3] == (data["demos_per_task"], data["demo_seed_start"]) and demos["randomization"] == 0.1
    assert first[4] == int(data["demos_per_task"] * factor)
    assert second[1:3] == (data["pretrain"]["demos_per_task"], data["pretrain"]["demo_seed_start"])
    assert pretrain["randomization"] == data["pretrain"]["randomization"]
    assert third[1] == 3 and third[4] == int(3 * factor)
    del config["scales"]["cpu"]["data"]["pretrain"]
    path = write(tmp_path, config, "no_pretrain.yaml")
    argv[2] = str(path)
    assert main([*argv, "--split", "pretrain"]) == 1
    assert f"{path}: scales.cpu.data.pretrain: not set" in capsys.readouterr().err


def test_videos_must_name_methods(config):
    bad = copy.deepcopy(config)
    bad["videos"]["methods"] = ["pi0", "pi2"]
    with pytest.raises(ConfigError, match=r"videos.methods: 'pi2' is not a method of `methods:`"):
        validate_config(bad)


def test_the_config_module_loads_jsonschema_without_the_slow_iri_checker():
    """pamae.common.config keeps rfc3987_syntax (a grammar built at import: 2 s a process) out of
    jsonschema's import, and leaves it importable afterwards."""
    code = (
        "import sys, pamae.common.config\n"
        "assert 'rfc3987_syntax' not in sys.modules, 'rfc3987_syntax was imported'\n"
        "pamae.common.config.load_config()\n"
        "import importlib.util\n"
        "if importlib.util.find_spec('rfc3987_syntax'):\n"
        "    import rfc3987_syntax\n"
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


# ----- the settings each workflow job reads ---------------------------------------------------


def test_pretraining_reads_no_finetuning_setting(config):
    """The issue's probe: the pretrain rule's params held the whole train block, so changing
    scales.smoke.train.finetune.lr reran pretraining."""
    from pamae.common.step_reads import settings_for

    loaded = load_config(DEFAULT_CONFIG, "smoke")
    before = settings_for("pretrain", loaded, "smoke")
    assert not [key for key in before if "finetune" in key or key.startswith("methods")]
    changed = copy.deepcopy(loaded)
    changed["scales"]["smoke"]["train"]["finetune"]["lr"] = 0.5
    assert settings_for("pretrain", changed, "smoke") == before
    assert settings_for("finetune", changed, "smoke", method="pi0") != settings_for(
        "finetune", loaded, "smoke", method="pi0"
    )
    # with its own split, pretraining holds nothing out: validation_episodes is not read
    assert "scales.smoke.train.validation_episodes" not in before
    del changed["scales"]["smoke"]["data"]["pretrain"]
    assert "scales.smoke.train.validation_episodes" in settings_for("pretrain", changed, "smoke")


def test_settings_for_names_each_key_as_config_yaml_writes_it(config):
    from pamae.common.step_reads import settings_for

    loaded = load_config(DEFAULT_CONFIG, "cpu")
    assert settings_for("collect", loaded, "cpu", split="pretrain") == {
        "scales.cpu.data.pretrain.demos_per_task": 60,
        "scales.cpu.data.pretrain.demo_seed_start": 500000,
        "scales.cpu.data.pretrain.randomization": 1.0,
        "scales.cpu.data.pretrain.dart_noise": 0,
        "scales.cpu.data.max_attempts_factor": 3,
    }
    # the fine-tuning split's own block: DART demos at the cpu scale, the pretraining split clean
    assert settings_for("collect", loaded, "cpu", split="demos")["scales.cpu.data.dart_noise"] == 0.1
    evaluate = settings_for("evaluate", loaded, "cpu", method="pi0_noisy")
    assert evaluate["methods.pi0_noisy.action_noise"] == 0.05 and evaluate["scales.cpu.eval.trials"] == 50
    assert settings_for("evaluate", loaded, "cpu", method="pi0")["methods.pi0.action_noise"] is None
    report = settings_for("report", loaded, "cpu")  # the tables' order is kept
    assert [name for name, _ in report["report.table2"]] == list(loaded["report"]["table2"])
    assert dict(report["methods.*.kind"])["pamae_pi0"] == "pamae"


@pytest.mark.parametrize(
    ("step", "module"),
    [
        ("render", "pamae.data.render"),
        ("label", "pamae.data.labels"),
        ("evaluate", "pamae.evaluation.eval"),
        ("video", "pamae.evaluation.video"),
    ],
)
def test_a_step_reads_every_setting_its_flags_override(step, module):
    """Each Setting a step's flags override is among the settings its rule's params hold."""
    import importlib

    from pamae.common.step_reads import settings_for

    loaded = load_config(DEFAULT_CONFIG, "smoke")
    module = importlib.import_module(module)
    settings = getattr(module, "SETTINGS", None) or module.THRESHOLDS
    read = settings_for(step, loaded, "smoke", method="pi0")
    for flag, setting in settings.items():
        key = setting.path("smoke")
        assert any(key == k or key.startswith(f"{k}.") for k in read), (flag, key)


def test_collect_reads_every_setting_of_its_split():
    from pamae.common.step_reads import SPLIT_BLOCKS, settings_for
    from pamae.data.collect import MAX_ATTEMPTS_FACTOR, split_settings

    loaded = load_config(DEFAULT_CONFIG, "smoke")
    for split, block in SPLIT_BLOCKS.items():
        read = settings_for("collect", loaded, "smoke", split=split)
        keys = {s.path("smoke") for s in split_settings(block).values()} | {MAX_ATTEMPTS_FACTOR.path("smoke")}
        assert keys == set(read), split


def test_every_workflow_rule_has_its_settings():
    """Every rule of workflow/rules/*.smk but the targets (rules that run nothing) names the step
    it runs in STEP_READS."""
    import re

    from pamae.common.config import REPO_ROOT
    from pamae.common.step_reads import STEP_READS

    jobs = {}
    for path in (REPO_ROOT / "workflow" / "rules").glob("*.smk"):
        for rule, body in re.findall(r"^rule (\w+):\n((?:    .*\n|\n)*)", path.read_text(), re.M):
            if "    shell:" in body:
                jobs[rule] = body
    assert set(jobs) == set(STEP_READS)
    for rule, body in jobs.items():
        assert f'reads("{rule}"' in body, rule
