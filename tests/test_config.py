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
