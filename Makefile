# make run  : create .venv if missing, install the runtime only, run the closed loop
# make test : create .venv, install the dev extra (torch CPU, onnx, test tools), run pytest
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin

.PHONY: run test clean

# setuptools >= 68 and wheel in the venv itself: `coldpick deploy install` builds the wheel without isolation.
$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check 'setuptools>=68' wheel

# setup.py builds the one compiled part, edge_runtime/_fastpath.c: a change to it reinstalls (rebuilds).
$(VENV)/.runtime: pyproject.toml setup.py edge_runtime/_fastpath.c | $(BIN)/python
	$(BIN)/pip install --quiet --disable-pip-version-check -e .
	touch $@

$(VENV)/.dev: pyproject.toml setup.py edge_runtime/_fastpath.c | $(BIN)/python
	$(BIN)/pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $@ $(VENV)/.runtime

run: $(VENV)/.runtime
	$(BIN)/coldpick run --picks 10

test: $(VENV)/.dev
	$(BIN)/python -m pytest

clean:
	rm -rf $(VENV) build *.egg-info edge_runtime/_fastpath.*.so
