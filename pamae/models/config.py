"""Typed view of config.yaml's model sizes (validated there by the JSON schema).

`ModelConfig` = sizes (scales.<S>.model + model_common); a scale changes sizes only. A method
(backbone, kind and that kind's hyper-parameters) is `pamae.models.methods.MethodConfig`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from pamae.features import ACTION_DIM, NUM_PHASES, STATE_DIM  # noqa: F401 - re-exported for the models

BACKBONES = ("pi0", "pi05")


@dataclass(frozen=True)
class ModelConfig:
    width: int
    heads: int
    mlp_ratio: int
    backbone_layers: int
    expert_layers: int
    expert_width: int
    image_channels: tuple[int, ...]
    image_grid: int
    horizon: int
    max_tokens: int
    state_bins: int
    flow_steps: int

    @classmethod
    def from_config(cls, config: dict, scale: str) -> ModelConfig:
        values = {**config.get("model_common", {}), **config["scales"][scale]["model"]}
        values["image_channels"] = tuple(values["image_channels"])
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in values.items() if k in names})

    def to_dict(self) -> dict:
        data = asdict(self)
        data["image_channels"] = list(self.image_channels)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        return cls(**{**data, "image_channels": tuple(data["image_channels"])})
