# One-command set-up and checks. `make test` and `make train` each do the whole
# set-up on first use (a fresh machine needs only Python 3.11 and make).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup spec check-spec lint typecheck test test-fast train clean

setup: $(STAMP) spec

$(STAMP): requirements.txt pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --ignore-requires-python cogment==2.10.1
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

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

clean:
	rm -rf $(VENV) mtasp/spec/generated
