# Quick start: `make demo` (set up, learn the car policy, evaluate, print, plot) and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test setup clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[dev,baselines]" torch==2.13.0
	touch $@

demo: setup
	$(BIN)/nsrl train car --seed 0 --out runs/demo

test: setup
	$(BIN)/python -m pytest -q -n 2 --durations=20 tests

clean:
	rm -rf $(VENV) runs .pytest_cache
