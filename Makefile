# Quick start: `make demo` then `make test`.  Everything installs into .venv.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.arxfdi-installed

.PHONY: demo test lint format bench clean

$(STAMP): pyproject.toml
	@echo "[make] creating virtual environment in $(VENV)"
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	@echo "[make] installing arxfdi and its dependencies (first time only)"
	$(BIN)/python -m pip install --quiet --progress-bar off -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/arxfdi demo annealing --force

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q -n 2

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	@echo "[make] installing the optional river baselines of the quality benchmark"
	$(BIN)/python -m pip install --quiet --progress-bar off -e '.[river]'
	$(BIN)/arxfdi bench quality
	$(BIN)/arxfdi bench speed

clean:
	rm -rf $(VENV) out .pytest_cache
