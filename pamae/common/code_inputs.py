"""The package files a workflow job runs: the import closure of its entry module, by `ast`.

Why: each rule declares the sources its command runs as inputs, so that editing one reruns the
jobs that run it, and only those. Lists of them kept by hand drift from the code (new modules are
forgotten; the task assets were never listed), so they are derived from the imports instead.
Nothing is imported: the Snakefile must parse fast, and importing torch or robosuite does not.
Imports inside functions count (the CLI and several steps import lazily), and so does every
package `__init__.py` on a module's path, since Python runs it before the module.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parents[1]
# data files that a subpackage's modules read at run time, relative to the package directory
PACKAGE_DATA = {"tasks": "tasks/assets"}


def code_inputs(*modules: str, package_dir: Path = PACKAGE_DIR) -> list[str]:
    """Sorted paths of every package file that running `modules` (e.g. "pamae.training.train")
    executes or reads."""
    files = set()
    for module in modules:
        files |= _closure(module, Path(package_dir))
    return sorted(str(path) for path in files)


@functools.cache
def _closure(module: str, package_dir: Path) -> frozenset[Path]:
    if _source(module, package_dir) is None:
        raise ValueError(f"{module!r} is not a module of the package at {package_dir}")
    seen: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        path = _source(name, package_dir)
        if name in seen or path is None:  # seen, or not ours (numpy), or an attribute, not a module
            continue
        seen.add(name)
        todo.append(name.rpartition(".")[0])  # the enclosing package's __init__.py runs first
        todo.extend(_imports(path, name))
    files = {_source(name, package_dir) for name in seen}
    for subpackage, data in PACKAGE_DATA.items():
        prefix = f"{package_dir.name}.{subpackage}"
        if any(name == prefix or name.startswith(prefix + ".") for name in seen):
            files |= {path for path in (package_dir / data).rglob("*") if path.is_file()}
    return frozenset(files)


def _source(module: str, package_dir: Path) -> Path | None:
    """The file that defines `module`, if it is a module of the package: x/__init__.py or x.py."""
    top, *parts = module.split(".")
    if top != package_dir.name:
        return None
    base = package_dir.joinpath(*parts)
    candidates = [base / "__init__.py", *([base.with_suffix(".py")] if parts else [])]
    return next((path for path in candidates if path.is_file()), None)


@functools.cache
def _imports(path: Path, module: str) -> tuple[str, ...]:
    """Absolute names of what `path` (module `module`) imports anywhere, functions included.

    `from a import b` yields both a and a.b, since b may be a submodule; the caller keeps only
    the names that are modules.
    """
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    names = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: `.` is the package of this module, `..` its parent
                anchor = ".".join(package[: len(package) - node.level + 1])
                base = f"{anchor}.{base}" if base else anchor
            names.append(base)
            names += [f"{base}.{alias.name}" for alias in node.names if alias.name != "*"]
    return tuple(names)
