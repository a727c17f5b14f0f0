"""The tier lists of conftest.py name tests that exist, so a renamed test cannot drop out of
`make check`'s slow tier into `make test` (or vanish from the lists) unnoticed."""

import ast
from pathlib import Path

import conftest

TESTS = Path(__file__).parent


def defined_tests(path: Path) -> set[str]:
    """Every test a test file defines, as `test_x` or `Class::test_x`."""
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name.startswith("test"):
            names.add(node.name)
        elif isinstance(node, ast.ClassDef) and node.name.startswith("Test"):
            names |= {
                f"{node.name}::{sub.name}"
                for sub in node.body
                if isinstance(sub, ast.FunctionDef) and sub.name.startswith("test")
            }
    return names


def test_listed_files_exist():
    missing = sorted(
        name for name in conftest.E2E_FILES | conftest.SLOW_FILES if not (TESTS / name).is_file()
    )
    assert not missing, f"tests/conftest.py lists files that do not exist: {missing}"


def test_listed_tests_exist_and_are_not_listed_twice():
    problems = []
    for key in sorted(conftest.SLOW_TESTS):
        file, name = key.split("::", 1)
        if not (TESTS / file).is_file():
            problems.append(f"{key}: no file {file}")
        elif name not in defined_tests(TESTS / file):
            problems.append(f"{key}: {file} has no test {name}")
        elif file in conftest.SLOW_FILES | conftest.E2E_FILES:
            problems.append(f"{key}: its whole file is listed already")
    assert not problems, "tests/conftest.py's SLOW_TESTS: " + "; ".join(problems)


def test_tier_key_drops_the_directory_and_the_parameters():
    class Item:
        path = Path("tests/test_x.py")
        nodeid = "tests/test_x.py::TestA::test_y[3-a]"

    assert conftest.tier_key(Item()) == "test_x.py::TestA::test_y"
