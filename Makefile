# lmd-pgn: every target sets itself up from nothing (a clean machine with Python 3.11).
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
WS      ?= apartment
PROFILE ?= default

.PHONY: setup test demo up down status schema bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# the CPU build of torch lies on this disk; a plain `torch` would download CUDA
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(BIN)/lmdpgn schema --check
	$(BIN)/python -m pytest -q tests
	bash tests/conformance/run.sh

# PROFILE: default (three workspaces, 200 test episodes), quick (one workspace, tiny budgets,
# data/quick), paper (VGG16 at 224 x 224, data/paper; hours without a GPU)
demo: $(STAMP)
	$(BIN)/lmdpgn demo --profile $(PROFILE)

up: $(STAMP)
	$(BIN)/lmdpgn up

down:
	test -x $(BIN)/lmdpgn && $(BIN)/lmdpgn down || true

status: $(STAMP)
	$(BIN)/lmdpgn status

schema: $(STAMP)
	$(BIN)/lmdpgn schema

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_mesh.py
	$(BIN)/python benchmarks/bench_core.py
	$(BIN)/python benchmarks/bench_sim.py
	$(BIN)/python benchmarks/bench_embedding.py
	$(BIN)/python benchmarks/bench_nnql.py
	$(BIN)/python benchmarks/bench_teacher.py

clean: down
	rm -rf $(VENV) run build *.egg-info .pytest_cache .hypothesis
