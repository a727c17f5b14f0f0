"""A recorded scene's MJCF, checked before MuJoCo reads it.

A store keeps each episode's MJCF (`model_file`) so that rendering and replay rebuild the exact
scene. MuJoCo follows every `file=` of that XML, so a store from elsewhere could make it read any
file on the machine; and robosuite writes absolute paths into its own install, so a store made in
another clone points into that clone's venv. Here every path must lie in robosuite's or our
package assets: those are moved to this install, anything else is refused, naming it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path, PurePosixPath

from pamae.tasks.sim import robosuite  # before any robosuite module: our process-wide settings

PATH_ATTRIBUTES = ("file", "meshdir", "texturedir", "assetdir")
# a recorded path containing one of these parts is re-rooted at the installed directory
ASSET_ROOTS = {
    "robosuite/models/assets": Path(robosuite.__file__).resolve().parent / "models" / "assets",
    "pamae/tasks/assets": Path(__file__).resolve().parent / "assets",
}


def relocated(path: str) -> str | None:
    """`path` moved to this install's asset directory, or None if it is in no asset directory."""
    posix = PurePosixPath(path)
    if ".." in posix.parts:
        return None
    if not posix.is_absolute():
        return path  # relative to a meshdir/texturedir, which is checked itself
    text = str(posix)
    for marker, root in ASSET_ROOTS.items():
        head, found, tail = text.partition(f"/{marker}")
        if found:
            return str(root) + tail
    return None


def checked_model_xml(xml: str, source: str = "model_file") -> str:
    """The MJCF with its asset paths in this install; ValueError for a path outside the assets
    or an <include> (a recorded model is self-contained)."""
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
            moved = relocated(value)
            if moved is None:
                raise ValueError(
                    f"{source}: <{element.tag} {attribute}={value!r}> points outside robosuite's and "
                    "pamae's asset directories; refusing to let MuJoCo read it"
                )
            if moved != value:
                replacements[f'{attribute}="{value}"'] = f'{attribute}="{moved}"'
    for old, new in replacements.items():
        xml = xml.replace(old, new)
    return xml
