# Everything a fresh machine needs: `make main` (set up, train briefly, evaluate) and `make test`.
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
export MUJOCO_GL ?= egl

.PHONY: install main test test-all lint format speed

$(VENV)/.installed: setup.cfg pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet -c constraints.txt torch==2.13.0
	$(PIP) install --quiet -c constraints.txt -e ".[tests,lint]"
	touch $@

install: $(VENV)/.installed

main: install
	$(PY) -m sb3_dualsmc demo

test: install
	$(PY) -m pytest -n 2 --durations=10 tests

test-all: install
	$(PY) -m pytest -n 2 -m "" tests

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: install
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .
