# Two entry points for a fresh machine: `make demo` (main job) and `make test` (lint + fast tier).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow test-all lint sim bench bench-guard paper clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/swarm run S2 --robots 21 --out runs/demo-S2 --force

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy swarm_agent world_sim shape_server

test: lint
	$(BIN)/pytest -m "not slow"

test-slow: $(STAMP)
	$(BIN)/pytest -m slow

test-all: lint
	$(BIN)/pytest

bench: $(STAMP)
	$(BIN)/swarm bench --json bench.json

bench-guard: $(STAMP)
	$(BIN)/swarm bench --quick

# Every figure and table of the paper and of docs/results.md (docs/results.md, "swarm paper").
paper: $(STAMP)
	$(BIN)/swarm paper --out runs/paper --jobs 2

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
