# Two commands do it all on a fresh machine:
#   make reproduce   set up, then run the main workflow at the default scale
#   make test        set up, then lint and run the test suite (what CI runs)
VENV ?= .venv
PYTHON ?= python3
CORES ?= 2
BIN := $(abspath $(VENV))/bin
export PATH := $(BIN):$(PATH)
export MUJOCO_GL ?= egl

.PHONY: setup reproduce test lint clean-smoke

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

test: lint
	$(BIN)/python -m pytest
