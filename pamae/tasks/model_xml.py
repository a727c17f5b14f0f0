"""A recorded scene's MJCF: written without this install's paths, checked before MuJoCo reads it.

A store keeps each episode's MJCF (`model_file`) so that rendering and replay rebuild the exact
scene. robosuite writes absolute paths into its own install (and ours into this package), so the
recorded form drops the install's root (`portable_model_xml`: "/robosuite/models/assets/...",
"/pamae/tasks/assets/..."), and a store is the same bytes in every clone. MuJoCo follows every
`file=` of that XML, so a store from elsewhere could make it read any file on the machine: on
reading (`checked_model_xml`) every path must lie in robosuite's or our package assets, and is
moved to this install (a store written with absolute paths, as older ones were, too); anything
else is refused, naming it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path, PurePosixPath
from xml.sax.saxutils import escape

from pamae.tasks.sim import robosuite  # before any robosuite module: our process-wide settings

PATH_ATTRIBUTES = ("file", "meshdir", "texturedir", "assetdir")
# a recorded path containing one of these parts is re-rooted at the installed directory
ASSET_ROOTS = {
    "robosuite/models/assets": Path(robosuite.__file__).resolve().parent / "models" / "assets",
    "pamae/tasks/assets": Path(__file__).resolve().parent / "assets",
}


def asset_part(path: str) -> tuple[str, str] | None:
    """(marker, tail) of an absolute `path` in an asset directory: the last "/<marker>" in it
    that is whole path parts, and what follows it ("" or "/..."); None outside the assets."""
    found = []
    for marker in ASSET_ROOTS:
        start = path.rfind(f"/{marker}")
        end = start + len(marker) + 1
        if start >= 0 and path[end : end + 1] in ("", "/"):
            found.append((start, marker, path[end:]))
    return max(found)[1:] if found else None


def rerooted(path: str, root: Callable[[str], str]) -> str | None:
    """An absolute `path` in an asset directory re-rooted at `root(marker)`, a relative one as it
    is (relative to a meshdir/texturedir, which is checked itself); None for anything else."""
    posix = PurePosixPath(path)
    if ".." in posix.parts:
        return None
    if not posix.is_absolute():
        return path
    part = asset_part(str(posix))
    return None if part is None else root(part[0]) + part[1]


def relocated(path: str) -> str | None:
    """`path` moved to this install's asset directory, or None if it is in no asset directory."""
    return rerooted(path, lambda marker: str(ASSET_ROOTS[marker]))


def portable(path: str) -> str | None:
    """`path` without the root of the install it lies in ("/robosuite/models/assets/..."), which
    `relocated` re-roots; None if it is in no asset directory."""
    return rerooted(path, lambda marker: f"/{marker}")


def attribute_text(attribute: str, value: str) -> str:
    """The attribute as MuJoCo's XML writer spells it: double quotes, entities escaped."""
    escaped = escape(value, {'"': "&quot;"})
    return f'{attribute}="{escaped}"'


def rewritten(xml: str, source: str, move: Callable[[str], str | None]) -> str:
    """The MJCF with every asset path replaced by `move(path)`; ValueError for a path that `move`
    refuses (None) or an <include> (a recorded model is self-contained)."""
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as err:
        raise ValueError(f"{source}: not valid MJCF XML ({err})") from None
    replacements = {}
    for element in root.iter():
        if element.tag == "include":
            raise ValueError(
                f"{source}: <include file={element.get('file')!r}> is not allowed in a recorded scene"
            )
        for attribute in PATH_ATTRIBUTES:
            value = element.get(attribute)
            if value is None:
                continue
            new = move(value)
            if new is None:
                raise ValueError(
                    f"{source}: <{element.tag} {attribute}={value!r}> points outside robosuite's and "
                    "pamae's asset directories; refusing to let MuJoCo read it"
                )
            if new != value:
                replacements[attribute_text(attribute, value)] = attribute_text(attribute, new)
    for old, replacement in replacements.items():
        xml = xml.replace(old, replacement)
    return xml


def checked_model_xml(xml: str, source: str = "model_file") -> str:
    """The MJCF with its asset paths in this install; ValueError for a path outside the assets
    or an <include> (a recorded model is self-contained)."""
    return rewritten(xml, source, relocated)


def portable_model_xml(xml: str, source: str = "model_file") -> str:
    """The MJCF as a store records it: every asset path without this install's root, so the
    same scene is the same string in every clone (`checked_model_xml` re-roots it on reading);
    ValueError, as there, for a path outside the assets or an <include>."""
    return rewritten(xml, source, portable)
