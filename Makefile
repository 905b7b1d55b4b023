# Quick start:  make demo  (install + run the daemon on the embedded default with a goal client)
#               make test  (install + lint and import layering + type-check + unit, integration and
#                           deployment tests)
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: demo run test lint typecheck pytest bench install clean

$(BIN)/skind: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(BIN)/skind

install: $(BIN)/skind

demo: install
	$(BIN)/skind demo

run: install
	$(BIN)/skind run

lint: install
	$(BIN)/ruff check skind hal drivers tests benchmarks
	$(BIN)/ruff format --check skind hal drivers tests benchmarks
	$(BIN)/lint-imports

typecheck: install
	$(BIN)/mypy

pytest: install
	$(BIN)/python -m pytest -q

test: lint typecheck pytest

bench: install
	$(BIN)/python benchmarks/loop.py
	$(BIN)/skind bench benchmarks/scenarios --controller qp --out bench-out

clean:
	rm -rf $(VENV) build *.egg-info .mypy_cache .ruff_cache .pytest_cache
