"""Typed views of config.yaml's model/method blocks (validated there by the JSON schema).

`ModelConfig` = sizes (scales.<S>.model + model_common); `MethodConfig` = one entry of
`methods:` (backbone, kind and that kind's hyper-parameters). A scale changes sizes only.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

BACKBONES = ("pi0", "pi05")
KINDS = ("dense", "labeled", "progress", "pamae")
STATE_DIM = 11
ACTION_DIM = 7
NUM_PHASES = 3


def check_prior_masses(experts: int, primary: float, secondary: float) -> None:
    """The phase priors p^(y) (pamae.phase_priors) fit: M >= 6, 0 < secondary < primary,
    primary + secondary < 1, and the share (1 - primary - secondary) / (M - 2) of every other
    expert below primary, so that expert m y is the unique argmax of row y."""
    if experts < 2 * NUM_PHASES:
        raise ValueError(
            f"phase priors need at least {2 * NUM_PHASES} experts (a primary and a secondary per phase), "
            f"got experts={experts}"
        )
    rest = (1.0 - primary - secondary) / (experts - 2)
    if not (0.0 < secondary < primary and primary + secondary < 1.0 and rest < primary):
        raise ValueError(
            f"phase prior masses do not fit: prior_primary={primary}, prior_secondary={secondary} "
            f"with experts={experts} (need 0 < prior_secondary < prior_primary, "
            f"prior_primary + prior_secondary < 1, and the other experts' share {rest:.4g} < prior_primary)"
        )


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


@dataclass(frozen=True)
class MethodConfig:
    name: str
    backbone: str
    kind: str
    # two-stage schedule (pamae, labeled)
    stage1_fraction: float = 0.0
    anneal_fraction: float = 0.3
    anneal_to: float = 0.1
    # PAMAE
    experts: int = 6
    top_k: int = 3
    param_ratio: float = 1.5
    upcycle_noise: float = 0.01
    prior_primary: float = 0.6  # p^(y) on expert m y (one primary expert per phase)
    prior_secondary: float = 0.3  # p^(y) on expert m y + 1; the other M - 2 share the rest
    lambda_b1: float = 0.0
    lambda_phase: float = 0.0
    lambda_route: float = 0.0
    lambda_smooth: float = 0.0
    lambda_lb: float = 0.0
    # ProgressVLA-style
    lambda_progress: float = 0.0
    lambda_forward: float = 0.0
    guidance_scale: float = 0.0

    def __post_init__(self) -> None:
        if self.kind == "pamae":  # fail when the config is read, not at the first Stage-2 step
            try:
                check_prior_masses(self.experts, self.prior_primary, self.prior_secondary)
            except ValueError as err:
                raise ValueError(f"methods.{self.name}: {err}") from None

    @classmethod
    def from_config(cls, config: dict, name: str) -> MethodConfig:
        methods = config.get("methods", {})
        if name not in methods:
            raise KeyError(f"methods.{name}: unknown method; defined: {', '.join(methods)}")
        names = {f.name for f in fields(cls)}
        entry = methods[name]
        return cls(name=name, **{k: v for k, v in entry.items() if k in names})

    @classmethod
    def backbone_only(cls, backbone: str) -> MethodConfig:
        """The pretraining 'method': a backbone variant with its dense expert."""
        if backbone not in BACKBONES:
            raise KeyError(f"unknown backbone {backbone!r}; expected one of {BACKBONES}")
        return cls(name=backbone, backbone=backbone, kind="dense")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> MethodConfig:
        return cls(**data)
