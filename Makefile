# chase: every target creates .venv when missing and installs the project into it.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
STAMP_TEST := $(VENV)/.installed-test
STAMP_BENCH := $(VENV)/.installed-bench

# A .venv whose python is missing, broken or another version than $(PY) (a clone moved between
# machines, a Python upgrade) is recreated; the check runs before any target.
PY_VERSION := $(shell $(PY) -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)
ifeq ($(PY_VERSION),)
$(error $(PY) does not run: install Python 3.11+ or pass PY=/path/to/python3.11)
endif
ifneq ($(wildcard $(VENV)),)
VENV_VERSION := $(shell $(BIN)/python -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)
ifneq ($(VENV_VERSION),$(PY_VERSION))
$(info $(VENV) is stale (its python: $(or $(VENV_VERSION),missing or broken); $(PY): $(PY_VERSION)): recreating it)
$(shell rm -rf $(VENV))
endif
endif

.PHONY: demo test test-quick lint bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	touch $@

$(STAMP_TEST): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[test]"
	touch $@

$(STAMP_BENCH): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[bench]"
	touch $@

demo: $(STAMP)
	mkdir -p runs
	$(BIN)/chase sim --scenario circle --out runs/demo

# The whole check: lint and types first (seconds), then every test on all cores (pytest-xdist; -n auto
# starts two workers more than cores, as the e2e tests mostly wait on real-time processes: tests/conftest.py).
test: lint
	$(BIN)/python -m pytest -n auto --dist loadgroup

# Unit tests only (no simulations of whole flights, no processes): the edit-run loop. -n auto is one
# worker per core here (tests/conftest.py): a second collection costs ~2.5 s of CPU and halves the
# ~60 s of test CPU on two cores; -n 0 would run serially (docs/RESULTS.md, test time, fourth pass).
test-quick: $(STAMP_TEST)
	$(BIN)/python -m pytest -n auto --dist loadgroup tests/unit

lint: $(STAMP_TEST)
	$(BIN)/python -m ruff check .
	$(BIN)/python -m mypy

bench: $(STAMP_BENCH)
	mkdir -p runs
	$(BIN)/chase bench --out runs/bench

clean:
	rm -rf $(VENV) runs .pytest_cache
