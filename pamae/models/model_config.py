"""Typed view of config.yaml's model sizes (validated there by the JSON schema), and what each
backbone variant name means.

`ModelConfig` = sizes (scales.<S>.model + model_common); a scale changes sizes only. A method
(backbone, kind and that kind's hyper-parameters) is `pamae.models.methods.MethodConfig`.

`VARIANTS`: pi0 and pi0.5 differ in three design choices at once (docs/design.md §7); a `Variant`
names each, so a diagnostic variant can change one of them (or add privileged scene state) and
measure what it is worth. pi0 and pi05 build exactly the modules they always did.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from pamae.common.features import ACTION_DIM, ENV_STATE_DIM, NUM_PHASES, STATE_DIM  # noqa: F401 - re-exported for the models
from pamae.common.registry import lookup


@dataclass(frozen=True)
class Variant:
    """A backbone variant's design choices.

    state_input: "expert" (a continuous state token in the action expert: pi0) or "tokens"
        (256-bin state tokens in the backbone prefix: pi0.5);
    time_conditioning: "fused" (an MLP fuses emb(tau) into each action token: pi0) or "adarms"
        (emb(tau) drives adaRMSNorm in every expert block: pi0.5);
    state_norm, action_norm: "zscore" or "quantile" (pamae.models.normalize);
    privileged: one more prefix token from the simulator's object state (a diagnostic of how
        perception-bound a scale is; never a reported method);
    grounding_weight: > 0 adds the grounding auxiliary objective with this weight whatever the
        recipe says (pi0_grounded, the study's variant); 0: the recipe's
        `model_common.grounding_weight` (`grounding_weight_of`);
    pointing_weight: > 0 adds the pointing objective with this weight: a head given a thing's
        name (its word embeddings) locates it in h_t, for every thing the task's instructions
        can name (`PamaeTask.pointing_targets`), unused at inference (a study).
    """

    state_input: str
    time_conditioning: str
    state_norm: str
    action_norm: str
    privileged: bool = False
    grounding_weight: float = 0.0
    pointing_weight: float = 0.0


VARIANTS: dict[str, Variant] = {
    "pi0": Variant("expert", "fused", "zscore", "zscore"),
    "pi05": Variant("tokens", "adarms", "quantile", "quantile"),
    # diagnostics (docs/diagnostics.md; config.yaml `diagnostics:`): pi0.5 with one of its choices undone
    "pi05_zscore_actions": Variant("tokens", "adarms", "quantile", "zscore"),
    "pi05_state_expert": Variant("expert", "adarms", "quantile", "quantile"),
    "pi05_fused_time": Variant("tokens", "fused", "quantile", "quantile"),
    # pi0 whose context also carries the simulator's object poses
    "pi0_privileged": Variant("expert", "fused", "zscore", "zscore", privileged=True),
    # pi0 taught where the named object is by an auxiliary head (docs/protocol.md, "Teaching the binding")
    "pi0_grounded": Variant("expert", "fused", "zscore", "zscore", grounding_weight=1.0),
    # pi0 taught to point at each object and bin by name (the same study)
    "pi0_pointing": Variant("expert", "fused", "zscore", "zscore", pointing_weight=1.0),
}
BACKBONES = tuple(VARIANTS)
REPORTED_BACKBONES = ("pi0", "pi05")  # the paper's two; the others are diagnostics


def variant_of(backbone: str) -> Variant:
    return lookup(VARIANTS, backbone, "backbone")


def grounding_weight_of(design: Variant, cfg: ModelConfig) -> float:
    """The weight of the grounding objective a backbone trains with: its variant's where it sets
    one, else the recipe's (every reported backbone learns to locate what the instruction names:
    docs/protocol.md, "Teaching the binding on rendered layouts")."""
    return design.grounding_weight or cfg.grounding_weight


def reads_env_state(design: Variant, cfg: ModelConfig) -> bool:
    """Whether training reads `pamae env-state` files: the object state of a privileged variant,
    the targets of a grounding or pointing head (inference reads them only if privileged)."""
    return design.privileged or grounding_weight_of(design, cfg) > 0 or design.pointing_weight > 0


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
    # > 0: every backbone has a grounding head, trained with this weight and unused at inference
    grounding_weight: float = 0.0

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
