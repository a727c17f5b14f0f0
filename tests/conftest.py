"""Shared fixtures, and the two test tiers.

`make test` runs `pytest -m "not slow and not e2e"`, the fast tier for between two edits;
`make check` runs every test (docs/design.md §13). The markers are given here, by file or by
test, rather than in the test files, so that the tiers are read and changed in one place. A
test named in neither list is in the fast tier, so a new test is fast unless it is put here
(or marked `@pytest.mark.slow` in its file). The lists come from per-test durations of the
whole suite (docs/measurements.md, "The test tiers"): a test is slow when its own time, or the
module fixture it needs, runs to tens of seconds. `tests/test_tiers.py` checks that every name
here still exists.
"""

from __future__ import annotations

import pytest
from _policy_data import make_stores

# the smoke-scale workflow end to end, through Snakemake
E2E_FILES = frozenset({"test_workflow.py"})

# every test of these files is slow
SLOW_FILES = frozenset(set())

# single slow tests, as "file::test" (a class's tests as "file::Class::test"; parameters left off)
SLOW_TESTS = frozenset(set())


def tier_key(item: pytest.Item) -> str:
    """The node `tests/test_x.py::test_y[param]` as `test_x.py::test_y`, the lists' form."""
    return f"{item.path.name}::{item.nodeid.split('::', 1)[1].split('[', 1)[0]}"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.name in E2E_FILES:
            item.add_marker(pytest.mark.e2e)
        if item.path.name in SLOW_FILES or tier_key(item) in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """Two tiny synthetic demo stores (16 px) and their phase labels: (demos, labels)."""
    return make_stores(tmp_path_factory.mktemp("stores"), count=2, image_size=16)
