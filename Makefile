# ftclab: `make run` runs the paper's fault scenario, `make test` runs the tests, `make bench` measures.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
# uv installs the same packages as pip from the same index in a fraction of the time (a fresh
# core install: 28 s against 3 min 47 s on a 2-core machine); pip stays the fallback where uv has
# no wheel. Native TLS: the system's certificates, as pip uses them.
export UV_NATIVE_TLS := 1
INSTALL = if [ -x $(BIN)/uv ]; then $(BIN)/uv pip install --quiet --python $(BIN)/python $(1); \
          else $(BIN)/python -m pip install --quiet $(1); fi
# `make run` needs the core packages only; the tests need the extras too (Pinocchio, Dask, MLflow, ...).
CORE := $(VENV)/.installed-core
DEV := $(VENV)/.installed-dev

.PHONY: run test bench paper clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet uv || echo "uv not available: installing with pip"

$(CORE): pyproject.toml | $(BIN)/python
	$(call INSTALL,-e .)
	touch $@

# The suite writes bytecode even where PYTHONDONTWRITEBYTECODE is set: otherwise on a fresh venv every
# process of it (two workers, and each ftclab, campaign or Dask worker a test starts) compiles anew every
# module it imports (~2.4 s of CPU for a `ftclab run`, against 1.0 s with bytecode). The first import writes
# the .pyc of what the suite uses (~10 s of CPU), less than compiling all of the venv at install (~35 s).
# Only .venv, src/ and tests/ get __pycache__ (git-ignored); a plugin's import never writes bytecode.
$(DEV): pyproject.toml | $(BIN)/python
	$(call INSTALL,-e ".[dev]")
	touch $@ $(CORE)

run: $(CORE)
	$(BIN)/ftclab run scenarios/fault.toml

# the suite on every core (pytest-xdist; worksteal: a worker that is done takes over queued tests), with the
# slowest tests named; `$(BIN)/python -m pytest tests/sim` runs a part in one process
test: $(DEV)
	env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest -n auto --dist worksteal --durations=15

bench: $(DEV)
	$(BIN)/python -m ftclab.dev.bench

paper: $(DEV)
	$(BIN)/ftclab reproduce

clean:
	rm -rf $(VENV) runs .pytest_cache
