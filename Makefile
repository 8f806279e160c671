# One venv, created on demand. `make demo` and `make test` are the two entry points.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export OPENBLAS_NUM_THREADS ?= 1
export WANDB_MODE ?= offline

.PHONY: setup test test-slow demo lint format bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -c constraints.txt -e ".[dev]"
	touch $(STAMP)

# Two workers (pytest-xdist); a module whose tests share module-scoped runs is one xdist_group.
test: setup
	$(BIN)/python -m pytest -m "not slow" -q -n 2 --dist loadgroup

test-slow: setup
	$(BIN)/python -m pytest -m slow -q

demo: setup
	$(BIN)/python recipes/ramco.py experiment=demo

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: setup
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: setup
	$(BIN)/python benchmarks/envs.py
	$(BIN)/python benchmarks/world_model.py
	$(BIN)/python benchmarks/planner.py

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache
