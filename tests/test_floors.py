"""The package's floors (STYLE.md): a module imports only from its own floor or the ones below.

Read statically from the sources (every `import pamae...` and `from pamae... import`), so a
new upward import, or a module nobody gave a floor, fails here.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "pamae"

# lowest first; a module's floor is that of the longest prefix that names it
FLOORS: list[tuple[str, ...]] = [
    # ground: robot-side features, atomic writes, config, devices: no pamae imports above
    (
        "pamae",
        "pamae.features",
        "pamae.atomic",
        "pamae.config",
        "pamae.controls",
        "pamae.device",
        "pamae.distributed",
        "pamae.code_inputs",
        "pamae.cli",
        "pamae.__main__",
    ),
    ("pamae.sim", "pamae.physics", "pamae.tasks"),  # the simulated tasks
    ("pamae.data",),  # demos, images, labels, stores
    # models: building blocks, then the method kinds, then what composes them
    (
        "pamae.models.config",
        "pamae.models.layers",
        "pamae.models.flow",
        "pamae.models.normalize",
        "pamae.models.backbone",
        "pamae.models.expert",
    ),
    ("pamae.models.methods",),
    ("pamae.models",),
    ("pamae.validation", "pamae.training", "pamae.train"),  # training
    # evaluation and reports
    (
        "pamae.eval",
        "pamae.references",
        "pamae.video",
        "pamae.metrics",
        "pamae.claims",
        "pamae.report",
        "pamae.summarize",
        "pamae.figures",
        "pamae.validation_report",
    ),
]


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def floor_of(module: str) -> int:
    best, floor = -1, None
    for level, prefixes in enumerate(FLOORS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, floor = len(prefix), level
    assert floor is not None, f"{module} has no floor: add it to FLOORS in {__file__}"
    return floor


def imports_of(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return {name for name in names if name == "pamae" or name.startswith("pamae.")}


def test_no_import_runs_upward():
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = module_name(path)
        for target in imports_of(path):
            if floor_of(target) > floor_of(module):
                upward.append(
                    f"{module} (floor {floor_of(module)}) imports {target} (floor {floor_of(target)})"
                )
    assert not upward, "\n".join(upward)


def test_the_floor_table_knows_a_made_up_module():
    assert floor_of("pamae.models.methods.pamae") == floor_of("pamae.models.methods")
    assert floor_of("pamae.models.vla") > floor_of("pamae.models.methods") > floor_of("pamae.models.expert")
    assert floor_of("pamae.features") == 0 < floor_of("pamae.tasks.base") < floor_of("pamae.data.store")
