"""The tier lists of conftest.py name tests that exist, so a renamed test cannot drop out of
`make check`'s slow tier into `make test` (or vanish from the lists) unnoticed."""

import ast
from pathlib import Path

import conftest
import pytest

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


@pytest.mark.parametrize("name", sorted(conftest.E2E_FILES | conftest.SLOW_FILES))
def test_listed_files_exist(name):
    assert (TESTS / name).is_file(), f"tests/conftest.py lists {name}, which does not exist"


@pytest.mark.parametrize("key", sorted(conftest.SLOW_TESTS))
def test_listed_tests_exist_and_are_not_listed_twice(key):
    file, name = key.split("::", 1)
    assert (TESTS / file).is_file(), f"tests/conftest.py lists {key}: no file {file}"
    assert name in defined_tests(TESTS / file), f"tests/conftest.py lists {key}: {file} has no test {name}"
    assert file not in conftest.SLOW_FILES | conftest.E2E_FILES, f"{key}: its whole file is listed already"


def test_tier_key_drops_the_directory_and_the_parameters():
    class Item:
        path = Path("tests/test_x.py")
        nodeid = "tests/test_x.py::TestA::test_y[3-a]"

    assert conftest.tier_key(Item()) == "test_x.py::TestA::test_y"
