"""The package's floors (STYLE.md): a module imports only from its own floor or the ones below.

Read statically from the sources (every `import pamae...` and `from pamae... import`), so a
new upward import, or a module nobody gave a floor, fails here.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "pamae"

# lowest first, one package each; a module's floor is that of the longest prefix that names it
FLOORS: list[str] = [
    "pamae.common",  # ground: robot-side features, atomic writes, config, devices
    "pamae.tasks",  # the simulated tasks and the simulator glue
    "pamae.data",  # demos, images, phase labels, stores
    "pamae.models",  # the policy, its backbones and the method kinds
    "pamae.training",  # pretraining and fine-tuning, validation L_fm
    "pamae.evaluation",  # closed-loop rollouts, references, videos
    "pamae.reporting",  # metrics, claims, tables, figures
    "pamae",  # the command line (pamae.cli), above every step it runs
]


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def floor_of(module: str) -> int:
    best, floor = -1, None
    for level, prefix in enumerate(FLOORS):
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
    assert floor_of("pamae.models.methods.made_up") == floor_of("pamae.models")
    assert floor_of("pamae.common.made_up") == 0 < floor_of("pamae.tasks.base") < floor_of("pamae.data.store")
    assert floor_of("pamae.cli") == len(FLOORS) - 1 > floor_of("pamae.reporting.report")


def test_only_the_command_line_sits_beside_the_packages():
    """Every module lives in the package of its floor; pamae/ itself holds only the entry points."""
    assert sorted(path.name for path in PACKAGE.glob("*.py")) == ["__init__.py", "__main__.py", "cli.py"]
    packages = {f"pamae.{path.parent.name}" for path in PACKAGE.glob("*/__init__.py")}
    assert packages == set(FLOORS) - {"pamae"}
