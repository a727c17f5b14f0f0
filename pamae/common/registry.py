"""Looking a name up in one of the code's registries (backbone variants, method kinds)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeVar

Entry = TypeVar("Entry")


def lookup(registry: Mapping[str, Entry], name: str, what: str) -> Entry:
    """registry[name], or a KeyError naming the unknown `what` and every known one."""
    if name not in registry:
        raise KeyError(f"unknown {what} {name!r}; expected one of {', '.join(registry)}")
    return registry[name]
