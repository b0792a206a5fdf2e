# lmd-pgn: every target sets itself up from nothing (a clean machine with Python 3.11).
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
WS      ?= apartment
PROFILE ?= default
# SECURE=1: the secure profile (TLS, mutual certificates, passwords, access control) with the
# credentials of `make certs` in deploy/certs/out; HOSTS: the router's other names (make certs)
SECURE  ?=
HOSTS   ?=
STUDENTS ?= mlp
CERTS   := deploy/certs/out
MESH_FLAGS := $(if $(SECURE),--secure $(CERTS))

.PHONY: setup test test-multihost demo up down status schema bench certs clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# the CPU build of torch lies on this disk; a plain `torch` would download CUDA
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lmdpgn schema --check
	$(BIN)/python -m pytest -q tests
	bash tests/conformance/run.sh

# router, simulator, embedding, teacher, transfer module and a student in separate network
# namespaces on a private subnet, secure profile on (skips, loudly, without root or `ip netns`)
test-multihost: $(STAMP)
	bash tests/multihost/run.sh

# PROFILE: default (three workspaces, 200 test episodes), quick (one workspace, tiny budgets,
# data/quick), paper (VGG16 at 224 x 224, data/paper; hours without a GPU); WS=FILE.yaml ...:
# these workspaces instead of the profile's (names or workspace files, docs/own_map.md)
demo: $(STAMP)
	$(BIN)/lmdpgn demo --profile $(PROFILE) $(if $(filter command line environment%,$(origin WS)),--workspace $(WS))

up: $(STAMP) $(if $(SECURE),$(CERTS)/users.txt)
	$(BIN)/lmdpgn up $(MESH_FLAGS) $(if $(DATA_DIR),--data-dir $(DATA_DIR)) $(if $(RUN_DIR),--run-dir $(RUN_DIR))

# a private CA, the router's certificate (127.0.0.1, localhost, HOSTS) and every principal's
# certificate, key and password (services/mesh/secure.py); what exists is kept
certs: $(STAMP)
	bash deploy/certs/make_certs.sh --out $(CERTS) --hosts "$(HOSTS)" \
		$$($(BIN)/python -m services.mesh.secure principals --students $(STUDENTS))

$(CERTS)/users.txt:
	$(MAKE) certs

down:
	test -x $(BIN)/lmdpgn && $(BIN)/lmdpgn down $(if $(RUN_DIR),--run-dir $(RUN_DIR)) || true

status: $(STAMP)
	$(BIN)/lmdpgn status $(MESH_FLAGS)

schema: $(STAMP)
	$(BIN)/lmdpgn schema

# every timing script of benchmarks/timings/, one after the other (the experiments, run by hand,
# are in benchmarks/experiments/)
bench: $(STAMP)
	$(BIN)/python -m benchmarks.timings.bench_mesh
	$(BIN)/python -m benchmarks.timings.bench_tls
	$(BIN)/python -m benchmarks.timings.bench_core
	$(BIN)/python -m benchmarks.timings.bench_sim
	$(BIN)/python -m benchmarks.timings.bench_render
	$(BIN)/python -m benchmarks.timings.bench_embedding
	$(BIN)/python -m benchmarks.timings.bench_record
	$(BIN)/python -m benchmarks.timings.bench_nnql
	$(BIN)/python -m benchmarks.timings.bench_teacher
	$(BIN)/python -m benchmarks.timings.bench_load
	$(BIN)/python -m benchmarks.timings.bench_student
	$(BIN)/python -m benchmarks.timings.bench_replicas
	$(BIN)/python -m benchmarks.timings.bench_gym

clean: down
	rm -rf $(VENV) run build *.egg-info .pytest_cache .hypothesis
