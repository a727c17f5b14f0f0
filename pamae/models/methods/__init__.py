"""The method kinds, one module each, and `MethodConfig`: one entry of config.yaml's `methods:`.

    KINDS = {dense, labeled, pamae, progress}      (base.MethodKind says what a kind owns)
    method = MethodConfig.from_config(config, "pamae_pi0")
    method.spec          the kind (builds the action module, its losses and their weights)
    method.params        the kind's hyper-parameters, every one from config.yaml

Adding a method of an existing kind (an ablation, another backbone) is one entry of
`methods:`; adding a kind is one module with a MethodKind subclass, listed here; its
parameters reach the config schema through `python -m pamae.models.schema`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from pamae.common.registry import lookup
from pamae.models.methods.base import MethodKind, NoParams, PairBatch
from pamae.models.methods.dense import Dense
from pamae.models.methods.labeled import Labeled
from pamae.models.methods.pamae import Pamae
from pamae.models.methods.progress import Progress
from pamae.models.model_config import BACKBONES

KINDS: dict[str, MethodKind] = {kind.name: kind for kind in (Dense(), Labeled(), Pamae(), Progress())}
# every loss term a run logs (losses.csv columns), L_fm first, then each kind's in KINDS order
TERMS: tuple[str, ...] = tuple(dict.fromkeys(("fm", *(t for k in KINDS.values() for t in k.terms))))

__all__ = ["KINDS", "TERMS", "MethodConfig", "MethodKind", "PairBatch", "kind_of"]


def kind_of(name: str) -> MethodKind:
    return lookup(KINDS, name, "method kind")


@dataclass(frozen=True)
class MethodConfig:
    """A method: its name, backbone (pi0 / pi05), kind and the kind's parameters."""

    name: str
    backbone: str
    kind: str
    params: Any

    @property
    def spec(self) -> MethodKind:
        return KINDS[self.kind]

    def loss_weights(self, step: int, total: int) -> dict[str, float]:
        """lambda of each of the kind's auxiliary terms at `step` (0-based) of `total` steps."""
        return self.spec.loss_weights(self.params, step, total)

    @classmethod
    def build(cls, name: str, backbone: str, kind: str, values: dict) -> MethodConfig:
        """Check the kind, the backbone and that `values` are exactly the kind's parameters."""
        where = f"methods.{name}"
        try:
            spec = kind_of(kind)
        except KeyError as err:
            raise ValueError(f"{where}.kind: {err.args[0]}") from None
        if backbone not in BACKBONES:
            raise ValueError(f"{where}.backbone: {backbone!r} is not one of {', '.join(BACKBONES)}")
        expected = [f.name for f in fields(spec.Params)]
        unknown = sorted(set(values) - set(expected))
        missing = [key for key in expected if key not in values]
        if unknown or missing:
            problems = []
            if unknown:
                problems.append(f"unknown {', '.join(unknown)}")
            if missing:
                problems.append(f"missing {', '.join(missing)}")
            raise ValueError(
                f"{where}: parameters of kind {kind!r} are {', '.join(expected) or 'none'}; "
                f"{'; '.join(problems)}"
            )
        params = spec.Params(**values)
        try:
            spec.check(params)
        except ValueError as err:
            raise ValueError(f"{where}: {err}") from None
        return cls(name, backbone, kind, params)

    @classmethod
    def from_config(cls, config: dict, name: str) -> MethodConfig:
        """A method of `methods:`, or a diagnostic one of `diagnostics.methods:` (never reported)."""
        methods = {**config.get("diagnostics", {}).get("methods", {}), **config.get("methods", {})}
        if name not in methods:
            raise KeyError(f"methods.{name}: unknown method; defined: {', '.join(methods)}")
        entry = dict(methods[name])
        return cls.build(name, entry.pop("backbone", None), entry.pop("kind", None), entry)

    @classmethod
    def backbone_only(cls, backbone: str) -> MethodConfig:
        """The pretraining 'method': a backbone variant with its dense expert."""
        if backbone not in BACKBONES:
            raise KeyError(f"unknown backbone {backbone!r}; expected one of {BACKBONES}")
        return cls(backbone, backbone, "dense", NoParams())

    def to_dict(self) -> dict:
        """Flat, as in config.yaml (what checkpoints and run settings record)."""
        return {"name": self.name, "backbone": self.backbone, "kind": self.kind, **asdict(self.params)}

    @classmethod
    def from_dict(cls, data: dict) -> MethodConfig:
        """From `to_dict`. A checkpoint of an older pamae recorded every kind's parameters in one
        flat dict: those that are not this kind's are dropped."""
        data = dict(data)
        name, backbone, kind = data.pop("name"), data.pop("backbone"), data.pop("kind")
        own = {f.name for f in fields(kind_of(kind).Params)}
        return cls.build(name, backbone, kind, {k: v for k, v in data.items() if k in own})
