# ftclab: `make run` runs the paper's fault scenario, `make test` runs the tests, `make bench` measures.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test bench paper clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/ftclab run scenarios/fault.toml

test: $(STAMP)
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python -m ftclab.dev.bench

paper: $(STAMP)
	$(BIN)/ftclab reproduce

clean:
	rm -rf $(VENV) runs .pytest_cache
