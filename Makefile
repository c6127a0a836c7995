# One-command set-up and checks. `make test` and `make train` each do the whole
# set-up on first use (a fresh machine needs only Python 3.11 and make).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# The locked install (docs/install.md): every package pinned with its hashes, resolved by uv
# from pyproject.toml's dependencies and extras; `make lock` regenerates both files.
LOCK := requirements.lock
COGMENT_LOCK := requirements-cogment.lock
PIP_VERSION := 26.3
UV_VERSION := 0.13.8
COGMENT_VERSION := 2.10.1
# Where this machine keeps the torch CPU wheel (pip's find-links here); pip finds it through pip.conf.
TORCH_WHEELS ?= /opt/wheels
LOCK_FLAGS := --generate-hashes --python-version 3.11 --python-platform x86_64-manylinux_2_28 \
	--find-links $(TORCH_WHEELS) --quiet

.PHONY: setup spec check-spec lint typecheck test test-fast train bench clean lock

setup: $(STAMP) spec

# The Cogment SDK last and without its dependencies: its metadata pins Python < 3.11 and
# grpcio < 1.49 (mtasp/sdk/requirement.py); what it imports is in requirements.lock.
$(STAMP): $(LOCK) $(COGMENT_LOCK) pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet pip==$(PIP_VERSION)
	$(PY) -m pip install --quiet --require-hashes -r $(LOCK)
	$(PY) -m pip install --quiet --require-hashes --no-deps --ignore-requires-python -r $(COGMENT_LOCK)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

# Python 3.10 for cogment alone: uv will not resolve it for the 3.11 its metadata excludes.
lock:
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet uv==$(UV_VERSION)
	$(VENV)/bin/uv pip compile pyproject.toml --extra dev $(LOCK_FLAGS) -o $(LOCK)
	echo "cogment==$(COGMENT_VERSION)" | $(VENV)/bin/uv pip compile - --no-deps --generate-hashes \
		--python-version 3.10 --quiet -o $(COGMENT_LOCK)

spec: $(STAMP)
	$(PY) -m mtasp.spec.build

check-spec: $(STAMP)
	$(PY) -m mtasp.spec.build --check

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# mypy over the library and the app's service folders (`[tool.mypy]` in pyproject.toml);
# it reads the protobuf stubs that `make spec` generates.
typecheck: setup
	$(VENV)/bin/mypy

# The full suite (CI): every test, the learning and whole-app runs included.
test: setup lint check-spec typecheck
	$(VENV)/bin/pytest

# The inner loop (under 2 minutes): everything but the tests marked slow (> ~20 s each:
# learning runs, whole-app runs as processes, the compose run).
test-fast: setup lint check-spec
	$(VENV)/bin/pytest -m "not slow" -q

train: setup
	$(VENV)/bin/mtasp train --preset fetch-reach-quick --run-dir runs/quickstart --overwrite

BENCH_STAMP := $(VENV)/.bench-installed
BENCH_OUT ?= runs/bench

$(BENCH_STAMP): requirements-bench.txt $(STAMP)
	$(PY) -m pip install --quiet -r requirements-bench.txt
	touch $@

# The throughput benchmarks, each writing its JSON to $(BENCH_OUT)/ (about 15 minutes on 2 cores).
bench: setup $(BENCH_STAMP)
	mkdir -p $(BENCH_OUT)
	nice -n 10 $(PY) benchmarks/updates.py --stacked-only --json $(BENCH_OUT)/updates.json
	nice -n 10 $(PY) benchmarks/allocator.py --json $(BENCH_OUT)/allocator.json
	nice -n 10 $(PY) benchmarks/distributed.py --lockstep-only --json $(BENCH_OUT)/lockstep.json
	nice -n 10 $(PY) benchmarks/peers.py --json $(BENCH_OUT)/peers.json
	nice -n 10 $(PY) benchmarks/startup.py --json $(BENCH_OUT)/startup.json

clean:
	rm -rf $(VENV) mtasp/spec/generated
