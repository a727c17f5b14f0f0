"""pamae.common.code_inputs: the import closure that every rule declares as its code inputs."""

import re
import subprocess
import sys
from pathlib import Path

import pytest
from test_workflow import planned_jobs, snakemake

from pamae.cli import COMMANDS
from pamae.common.code_inputs import code_inputs

REPO = Path(__file__).resolve().parent.parent

FAKE_PACKAGE = {
    "__init__.py": "",
    "a.py": "import os\nimport fake.b\nfrom . import c\nfrom fake.b import NAME\n",
    "b.py": "from fake.sub import leaf\nNAME = 1\n",  # from-package-import of a submodule
    "c.py": "def later():\n    from .sub.leaf import f as g\n    return g\n",  # lazy and relative
    "sub/__init__.py": "",
    "sub/leaf.py": "from .. import a  # a cycle: a -> b -> sub.leaf -> a\n\ndef f():\n    pass\n",
    "lazy.py": "def f():\n    import fake.tasks.t\n",
    "unused.py": "import fake.a\n",
    "tasks/__init__.py": "",
    "tasks/t.py": "from pathlib import Path\nASSET = Path(__file__).parent / 'assets' / 'x.xml'\n",
    "tasks/assets/x.xml": "<mujoco/>\n",
}


@pytest.fixture
def fake(tmp_path) -> Path:
    package = tmp_path / "fake"
    for name, text in FAKE_PACKAGE.items():
        (package / name).parent.mkdir(parents=True, exist_ok=True)
        (package / name).write_text(text)
    return package


def closure(package: Path, *modules: str) -> list[str]:
    return [str(Path(p).relative_to(package)) for p in code_inputs(*modules, package_dir=package)]


def test_closure_follows_absolute_relative_submodule_and_lazy_imports_through_a_cycle(fake):
    expected = ["__init__.py", "a.py", "b.py", "c.py", "sub/__init__.py", "sub/leaf.py"]
    assert closure(fake, "fake.a") == expected
    assert closure(fake, "fake.sub.leaf") == expected  # the same cycle entered elsewhere
    assert closure(fake, "fake.b", "fake.c") == expected


def test_closure_has_the_packages_on_the_path_and_the_task_assets(fake):
    assert closure(fake, "fake") == ["__init__.py"]
    expected = ["__init__.py", "lazy.py", "tasks/__init__.py", "tasks/assets/x.xml", "tasks/t.py"]
    assert closure(fake, "fake.lazy") == expected


def test_an_unknown_entry_module_is_an_error(fake):
    with pytest.raises(ValueError, match="fake.nope"):
        code_inputs("fake.nope", package_dir=fake)


# what importing a module puts in sys.modules: the package files it runs at import time
PROBE = (
    "import importlib, sys; importlib.import_module(sys.argv[1]); "
    "print(*(m.__file__ for n, m in sys.modules.items() if n.split('.')[0] == 'pamae' and m.__file__),"
    " sep='\\n')"
)


@pytest.mark.parametrize(
    "module",
    ["pamae.training.train", "pamae.evaluation.eval", "pamae.data.collect", "pamae.evaluation.video"],
)
def test_closure_covers_every_pamae_module_an_import_loads(module):
    result = subprocess.run(
        [sys.executable, "-c", PROBE, module], cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-2000:]
    loaded = {str(Path(p).resolve()) for p in result.stdout.split()}
    assert str(REPO / "pamae" / f"{module.removeprefix('pamae.').replace('.', '/')}.py") in loaded
    undeclared = loaded - set(code_inputs(module))
    assert not undeclared, f"imported but not declared: {sorted(undeclared)}"


def test_every_job_declares_the_closure_of_the_module_its_command_runs(tmp_path):
    result = snakemake(tmp_path, "all", "--dry-run", "--printshellcmds")
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    checked, aggregates = set(), set()
    pattern = r"^rule (\w+):\n    input: (.*)\n(?:    .*\n)*Shell command: (.*)$"  # as a dry run prints it
    jobs = re.finditer(pattern, result.stdout, re.M)
    for rule, inputs, command in (job.groups() for job in jobs):
        if command == "None":  # a target rule (all) that only names files
            aggregates.add(rule)
            continue
        for step in command.split(" && "):  # a chained command: every step's closure counts
            entry = re.match(r"pamae ([\w-]+)|python -m ([\w.]+)", step)
            assert entry, f"{rule} runs neither `pamae <command>` nor `python -m <module>`: {step}"
            module = COMMANDS[entry[1]][0] if entry[1] else entry[2]
            task = re.search(r"--task (\w+)", step)
            declared = set(code_inputs(module, *([f"pamae.tasks.{task[1]}"] if task else [])))
            missing = declared - set(inputs.split(", "))
            assert not missing, f"{rule} does not declare {sorted(missing)} (from `{step[:60]}`)"
        checked.add(rule)
    assert checked | aggregates == set(planned_jobs(result.stdout))
    assert {"collect", "render", "label", "pretrain", "finetune", "evaluate", "params_table"} <= checked
