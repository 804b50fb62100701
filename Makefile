# clutterbench: every set-up step lives here. `make demo` and `make test` work on a fresh machine.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup vulkan chromium demo test test-slow clean

# Virtual environment with the pinned lock (torch 2.13.0 is the CPU build on this machine's disk),
# then the package itself in editable mode without re-resolving its dependencies.
$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip==26.3
	$(BIN)/pip install --quiet -r requirements.lock
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python -c "import clutterbench.datagen, clutterbench.models, clutterbench.eval"
	touch $(STAMP)

setup: $(STAMP) vulkan

# CPU Vulkan (Mesa lavapipe >= 23) for the `sapien` observation backend; a Debian package, needs root.
vulkan:
	bash scripts/install-vulkan.sh

# Headless Chromium for the slow tier's browser test of the rerun web viewer; a Debian package, needs root.
chromium:
	bash scripts/install-chromium.sh

demo: $(STAMP)
	$(BIN)/clutterbench demo --out runs/demo

test: $(STAMP) vulkan
	$(BIN)/python -m pytest -q

test-slow: $(STAMP) vulkan chromium
	$(BIN)/python -m pytest -q -m slow

clean:
	rm -rf $(VENV) runs .pytest_cache
