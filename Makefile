# Two commands do it all on a fresh machine:
#   make reproduce   set up, then run the main workflow at the default scale
#   make check       set up, then lint and run every test (what CI runs)
# Between edits:
#   make test        set up, then lint and run the fast tier (tests not marked slow or e2e)
VENV ?= .venv
PYTHON ?= python3
CORES ?= 2
BIN := $(abspath $(VENV))/bin
export PATH := $(BIN):$(PATH)
export MUJOCO_GL ?= egl

.PHONY: setup reproduce test check lint clean-smoke

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml requirements.lock scripts/install_system_deps.sh
	./scripts/install_system_deps.sh
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $@

reproduce: setup
	$(BIN)/snakemake --cores $(CORES) all

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/snakemake --lint

# the tiers: the markers are given in tests/conftest.py (docs/design.md §13)
test: lint
	$(BIN)/python -m pytest -m "not slow and not e2e"

check: lint
	$(BIN)/python -m pytest
