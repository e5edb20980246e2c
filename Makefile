# The two commands of the README. Each sets up its own virtual environment from scratch
# (idempotent) so that it works on a fresh machine with only Python 3.11.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test lint setup

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

setup: $(BIN)/python
	$(BIN)/python -m pip install --quiet --editable ".[test]"

# Main job: simulator + diagnostic service + OBD client on python-can's virtual bus.
demo: setup
	$(BIN)/fdi-service demo $(ARGS)

# Tests, then the linters (a lint failure fails the run).
test: setup
	$(BIN)/python -m pytest $(PYTEST_ARGS)
	$(BIN)/ruff check .
	$(BIN)/mypy
