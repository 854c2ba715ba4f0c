# One entry point for set-up, the pipeline and the tests.
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
DVC := $(VENV)/bin/dvc
# dvc.yaml's commands say `python`: the venv's, via PATH.
export PATH := $(abspath $(VENV))/bin:$(PATH)
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: setup repro test test-fast bench report clean-venv

setup: $(VENV)/.installed

$(VENV)/.installed: requirements.txt pyproject.toml scripts/install-system-deps.sh
	./scripts/install-system-deps.sh
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first: the CPU build on this disk (a plain resolve would pull a CUDA build).
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps -e .
	# umap-learn compiles its numba kernels on first import (~2 min): do it once here.
	$(PY) -c "import umap"
	touch $@

repro: setup
	$(DVC) repro

# The tests run on TEST_WORKERS pytest-xdist workers (the suite is mostly one process at a time, so
# two workers use a 2-core machine's second core); worksteal balances the few long integration tests.
TEST_WORKERS ?= 2

test: setup
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist worksteal --durations=15

test-fast: setup
	$(PY) -m pytest -q -m "not slow"

bench: setup
	$(PY) -m benchmarks.pursuit_sim

# docs/results/*.md and the README's headline table, from the committed metrics/ and plots/ files.
report: setup
	$(PY) -m scripts.report

clean-venv:
	rm -rf $(VENV)
