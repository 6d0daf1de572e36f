# Two commands on a fresh machine with python3: `make demo` and `make test`.
# Each creates .venv (once) and installs egokin into it.

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: demo test test-all bench-physics export clean venv

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test,plot,warp]"
	touch $(STAMP)

venv: $(STAMP)

# Fast tier: everything but the tests marked slow.
test: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/python -m pytest -q -m "not slow" --durations=15 $(PYTEST_ARGS)

# Every test, the slow tier included.
test-all: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/python -m pytest -q $(PYTEST_ARGS)

export: $(STAMP)
	$(BIN)/egokin model export out/humanoid.xml --objects chair,box,obstacle,platform

bench-physics: $(STAMP)
	$(BIN)/egokin bench physics

clean:
	rm -rf $(VENV) .pytest_cache out

# The demo: the motion of the shipped clip (assets/demo) estimated, into
# estimate.npz, metrics.json, side_by_side.mp4 and index.html.
DEMO_OUT ?= out/demo
demo: $(STAMP)
	$(BIN)/egokin demo --out $(DEMO_OUT)
	@echo "demo outputs in $(DEMO_OUT)/ (index.html, side_by_side.mp4, estimate.npz, metrics.json)"
