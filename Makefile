# depthstream: every target creates .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# torch/torchvision are pinned to the releases this project is developed against.
TORCH_PINS := torch==2.14.1 torchvision==0.29.1

.PHONY: quickstart test lint bench clean-venv

$(BIN)/depthstream: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q $(TORCH_PINS)
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $(BIN)/depthstream

quickstart: $(BIN)/depthstream
	$(BIN)/depthstream quickstart

test: $(BIN)/depthstream
	$(BIN)/python -m pytest

lint: $(BIN)/depthstream
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/lint-imports --no-cache

clean-venv:
	rm -rf $(VENV)
