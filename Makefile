# Two commands on a fresh machine with python3: `make demo` and `make test`.
# Each creates .venv (once) and installs egokin into it.

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: demo test test-all bench-physics export clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test,plot]"
	touch $(STAMP)

venv: $(STAMP)

# Fast tier: everything but the tests marked slow.
test: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/python -m pytest -q -m "not slow" $(PYTEST_ARGS)

# Every test, the slow tier included.
test-all: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/python -m pytest -q $(PYTEST_ARGS)

export: $(STAMP)
	$(BIN)/egokin model export out/humanoid.xml --objects chair,box,obstacle,platform

bench-physics: $(STAMP)
	$(BIN)/egokin bench physics

clean:
	rm -rf $(VENV) .pytest_cache out
