# The two front-door commands: `make serve` runs the study locally, `make test` runs every test.
# Both work from a fresh clone on a machine with Python 3.11+; they create .venv themselves.

PYTHON ?= python3
HOST ?= 127.0.0.1
PORT ?= 8000
WORKERS ?= 1
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# ESLint for the pages' scripts (package.json, package-lock.json; no build step).
NODE_STAMP := node_modules/.installed

export HOST PORT

.PHONY: serve test install lint test-deps pytest clean help

help:
	@echo "make serve   install, migrate, generate the stimuli, serve on http://$(HOST):$(PORT)"
	@echo "make test    install and run every test (lint, unit, PostgreSQL, browser)"

$(STAMP): pyproject.toml constraints.txt
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "calib needs Python 3.11 or newer, found " + sys.version.split()[0])'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e '.[test]'
	@touch $(STAMP)

install: $(STAMP)

$(NODE_STAMP): package.json package-lock.json
	npm ci --no-audit --no-fund --loglevel=error
	@touch $(NODE_STAMP)

serve: $(STAMP)
	$(PY) -m app serve --host $(HOST) --port $(PORT) --workers $(WORKERS)

lint: $(STAMP) $(NODE_STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy
	npx --no-install eslint static/js tests/js eslint.config.js

test-deps:
	@bash scripts/test-deps.sh

# Every test, then the ones that drive the real server again on PostgreSQL with 4 workers.
pytest: $(STAMP)
	node --test tests/js
	$(PY) -m pytest $(PYTEST_ARGS)
	TEST_LIVE_DATABASE=postgresql $(PY) -m pytest -m live $(PYTEST_ARGS)

test: $(STAMP) test-deps lint pytest

clean:
	rm -rf $(VENV) node_modules .pytest_cache .mypy_cache .ruff_cache test-artifacts
