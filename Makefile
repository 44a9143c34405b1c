# Two commands: `make setup` (a venv with everything, the three packages editable) and
# `make test` (lint, type check, the test suite). Nothing to source, nothing to export.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: setup test lint typecheck bench clean

setup:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt -c constraints.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation \
		-e src/offemma_msgs_py -e src/offemma_segment -e src/offemma_planner
	$(BIN)/python -c "import rclpy, torch, transformers, rosbags, cv2; print('set-up OK')"

lint:
	$(BIN)/ruff check .

typecheck:
	$(BIN)/mypy

test: lint typecheck
	$(BIN)/python -m pytest

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache
