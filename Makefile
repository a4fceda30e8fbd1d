# Two entry points for a fresh machine: `make demo` (main job) and `make test` (lint + fast tier).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo demo-compose compose-check engine engine-down test test-hosts test-slow test-all lint sim bench bench-guard bench-tick paper clean

# Every extra (sim, console, record, deploy) plus test, at the versions of constraints.txt.
$(STAMP): pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -c constraints.txt -e '.[all,test,peers]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/swarm run S2 --robots 21 --out runs/demo-S2 --force

# The team as containers: a private Docker daemon where none runs, the image (on a debootstrapped
# base where no registry answers), then a 4-robot compose demo to its summary.json. With the
# vfs driver, creating a container copies the image, which can outlast docker-compose's 60 s
# HTTP timeout on a busy machine: hence COMPOSE_HTTP_TIMEOUT.
COMPOSE_DIR ?= runs/compose-demo
compose-check:  # no Docker here: one line at once, not a 60 s wait for a dockerd that is not there
	deploy/container-engine.sh check

engine:
	deploy/container-engine.sh image

engine-down:
	deploy/container-engine.sh down

ENGINE_SH := $(CURDIR)/deploy/container-engine.sh
demo-compose: compose-check $(STAMP) engine
	rm -rf $(COMPOSE_DIR)/runs
	$(BIN)/swarm deploy compose --robots 4 --router python --duration 20 \
		--publish 127.0.0.1:0 --out $(COMPOSE_DIR)
	cd $(COMPOSE_DIR) && eval "$$($(ENGINE_SH) env)" && \
		export SWARM_BASE=$$($(ENGINE_SH) base | tail -n1) && \
		export COMPOSE_HTTP_TIMEOUT=600 && \
		{ docker-compose down -v --remove-orphans > /dev/null 2>&1 || true; \
		  docker-compose up --build --abort-on-container-exit --exit-code-from world-sim; rc=$$?; \
		  docker-compose down -v --remove-orphans; exit $$rc; }
	@test -f $(COMPOSE_DIR)/runs/S2-run/summary.json && echo "summary: $(COMPOSE_DIR)/runs/S2-run/summary.json"

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy swarm_agent world_sim shape_server
	PYTHONPATH=. $(BIN)/lint-imports --no-cache pyproject.toml

test: lint
	$(BIN)/pytest -m "not slow"

# The tests that compare hosts (floats, numpy columns, numba, lockstep against in-process),
# again with numpy's AVX-512 loops switched off: the outputs must hold to the tests' stated
# tolerances on either set of SIMD loops (CI runs this after `make test`).
HOST_TESTS := tests/test_kernel_golden.py tests/test_kernel.py tests/test_jit.py \
	tests/test_world_step_compiled.py tests/test_distributed.py::test_lockstep_run_equals_in_process
test-hosts: $(STAMP)
	NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR" $(BIN)/pytest -p no:cacheprovider $(HOST_TESTS)

test-slow: $(STAMP)
	$(BIN)/pytest -m slow --durations=0 --durations-min=5

test-all: lint
	$(BIN)/pytest

bench: $(STAMP)
	$(BIN)/swarm bench --json bench.json

bench-guard: $(STAMP)
	$(BIN)/swarm bench --quick

# make demo's lockstep tick (21 agents, S2, 60 s): tick p50/p99, real-time factor, CPU per tick
# by process and thread (docs/benchmarks.md, "The lockstep tick").
bench-tick: $(STAMP)
	$(BIN)/python -m swarm_agent.bench.distributed --robots 21 --duration 60 --modes lockstep

# Every figure and table of the paper and of docs/results.md (docs/results.md, "swarm paper").
paper: $(STAMP)
	$(BIN)/swarm paper --out runs/paper --jobs 2

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
