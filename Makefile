# Two commands do all the set-up on a fresh machine:
#   make run    - install into .venv, then run the fine-stage step scenario as two processes
#   make test   - install into .venv with the test extras, then run the whole test suite
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test install benchmark

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

install: $(BIN)/python
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'

run: install
	$(BIN)/canrig-step --out results

test: install
	$(BIN)/python -m pytest -q

benchmark: install
	$(BIN)/python benchmarks/loop_benchmark.py
