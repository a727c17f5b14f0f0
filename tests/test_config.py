"""Config validation: unknown keys, wrong types and unknown scales stop with the key named."""

import copy

import pytest
import yaml

from pamae.config import DEFAULT_CONFIG, ConfigError, load_config, scale_settings, validate_config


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
    from pamae.controls import action_noise, policy_method, trained_methods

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
