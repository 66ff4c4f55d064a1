# Two commands: `make demo` (set up and run the synthetic end-to-end demo) and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install test test-fast demo bench lint clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)  # ruff (lint with the docstring rules, format), the import layers, then the suite
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports --no-cache
	$(PY) -m pytest -q -n auto

test-fast: $(STAMP)  # everything but the end-to-end runs marked slow (recipes, DDP, demo)
	$(PY) -m pytest -q -n auto -m "not slow"

demo: $(STAMP)
	$(VENV)/bin/hgloc demo --out cache/demo

bench: $(STAMP)
	$(PY) -m benchmarks.run_all

lint: $(STAMP)
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check . && $(VENV)/bin/lint-imports --no-cache

clean:
	rm -rf $(VENV) cache/demo
