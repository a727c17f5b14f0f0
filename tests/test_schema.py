"""The config schema's generated parts are what the code declares (pamae.models.schema), and a
method setting declared once, as a field of its kind's Params, reaches validation, the method's
config and the settings of exactly the jobs that read it."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import pytest
import yaml

from pamae.common.config import SCHEMA_FILE, DefaultsValidator, key_path, load_config
from pamae.common.step_reads import settings_for
from pamae.models import schema
from pamae.models.methods import KINDS, MethodConfig
from pamae.models.methods.base import WEIGHT, MethodKind, param
from pamae.models.methods.dense import Dense
from pamae.models.model_config import BACKBONES
from pamae.tasks import TASKS


@dataclass(frozen=True)
class SharpParams:
    lambda_sharp: float = param(WEIGHT)  # made up: a weight no kind has
    sharp_steps: int = param({"type": "integer", "minimum": 1})


class Sharp(Dense):
    """A made-up kind: the dense expert with two parameters of its own."""

    name = "sharp"
    Params = SharpParams


def test_the_schema_file_is_what_the_code_declares():
    text = SCHEMA_FILE.read_text()
    assert schema.render(text) == text, "run: python -m pamae.models.schema"
    assert schema.main(["--check"]) == 0
    method = yaml.safe_load(text)["$defs"]["method"]
    assert method["properties"]["backbone"]["enum"] == list(BACKBONES)
    assert method["properties"]["kind"]["enum"] == [*KINDS, "control"]
    assert yaml.safe_load(text)["properties"]["tasks"]["items"]["enum"] == list(TASKS)


def test_the_check_fails_on_a_hand_edited_generated_part(tmp_path):
    stale = tmp_path / "schema.yaml"
    stale.write_text(SCHEMA_FILE.read_text().replace("enum: [dense, labeled", "enum: [labeled"))
    assert schema.main(["--check", "--file", str(stale)]) == 1
    assert schema.main(["--file", str(stale)]) == 0
    assert stale.read_text() == SCHEMA_FILE.read_text()


def test_a_params_field_without_its_values_is_refused():
    @dataclass(frozen=True)
    class Bare:
        lambda_bare: float

    class BareKind(Dense):
        name = "bare"
        Params = Bare

    with pytest.raises(ValueError, match="lambda_bare: declare its values"):
        schema.method_schema({**KINDS, "bare": BareKind()})


def made_up_schema() -> dict:
    return yaml.safe_load(schema.render(SCHEMA_FILE.read_text(), kinds={**KINDS, "sharp": Sharp()}))


def problems(config: dict, schema_dict: dict) -> list[str]:
    return sorted(f"{key_path(e)}: {e.message}" for e in DefaultsValidator(schema_dict).iter_errors(config))


def test_a_made_up_setting_is_declared_once_and_reaches_the_jobs_that_read_it(monkeypatch):
    config = load_config(scale="smoke")
    config["methods"]["sharp_pi0"] = {
        "backbone": "pi0",
        "kind": "sharp",
        "lambda_sharp": 0.5,
        "sharp_steps": 3,
    }
    made_up = made_up_schema()
    assert problems(config, made_up) == []
    # the schema of the Params field: its type and range, and required for its kind only
    wrong = copy.deepcopy(config)
    wrong["methods"]["sharp_pi0"]["lambda_sharp"] = -1.0
    assert problems(wrong, made_up) == ["methods.sharp_pi0.lambda_sharp: -1.0 is less than the minimum of 0"]
    del wrong["methods"]["sharp_pi0"]["lambda_sharp"]
    assert problems(wrong, made_up) == ["methods.sharp_pi0: 'lambda_sharp' is a required property"]
    # the schema the code does not declare it in refuses it
    assert any("sharp" in p for p in problems(config, yaml.safe_load(SCHEMA_FILE.read_text())))

    monkeypatch.setitem(KINDS, "sharp", Sharp())
    method = MethodConfig.from_config(config, "sharp_pi0")
    assert method.params == SharpParams(lambda_sharp=0.5, sharp_steps=3)
    assert isinstance(method.spec, MethodKind)

    # a changed value changes the settings of the method's fine-tune (so its rule reruns, and
    # what follows it), never those of another method's fine-tune or of pretraining
    changed = copy.deepcopy(config)
    changed["methods"]["sharp_pi0"]["lambda_sharp"] = 0.25
    for step, method_name in (("finetune", "sharp_pi0"), ("finetune", "pi0"), ("pretrain", None)):
        before = settings_for(step, config, "smoke", method=method_name)
        after = settings_for(step, changed, "smoke", method=method_name)
        assert (before != after) == (method_name == "sharp_pi0"), (step, method_name)
    assert (
        settings_for("finetune", changed, "smoke", method="sharp_pi0")["methods.sharp_pi0"]["lambda_sharp"]
        == 0.25
    )
