"""Methods for tests: the repo config's entry of a kind, with some parameters overridden."""

from __future__ import annotations

from pamae.common.config import DEFAULT_CONFIG, load_config
from pamae.models.methods import MethodConfig

EXAMPLE = {"dense": "pi0", "labeled": "pi0_labeled", "progress": "progressvla", "pamae": "pamae_pi0"}


def method_of(kind: str, name: str | None = None, backbone: str = "pi0", **overrides) -> MethodConfig:
    """config.yaml's method of this kind (pamae_pi0 for pamae, ...) with `overrides` applied."""
    entry = dict(load_config(DEFAULT_CONFIG)["methods"][EXAMPLE[kind]])
    entry.pop("backbone")
    entry.pop("kind")
    return MethodConfig.build(name or EXAMPLE[kind], backbone, kind, {**entry, **overrides})
