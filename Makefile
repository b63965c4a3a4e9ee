# usv-cosim: `make demo` and `make test` work on a fresh clone with nothing done first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
FMU_DIR := build/fmus
FMUS   := $(FMU_DIR)/USVPlant.fmu $(FMU_DIR)/USVController.fmu
FMU_SOURCES := $(wildcard fmus/*.py controller/*.py) pyproject.toml
NATIVE_MODELS := $(patsubst fmus/native/models/%/model.py,%,$(wildcard fmus/native/models/*/model.py))
NATIVE_FMUS := $(foreach v,fmi2 fmi3,$(foreach m,$(NATIVE_MODELS),$(FMU_DIR)/native/$(v)/$(m).fmu))
NATIVE_SOURCES := $(shell find fmus/native -name '*.[ch]' -o -name '*.py') $(wildcard fmus/*.py controller/*.py)

.PHONY: all venv fmus demo test bench lock clean

all: fmus

venv: $(STAMP)

# the pinned versions of requirements-dev.lock, then the project itself (editable, no resolution)
$(STAMP): pyproject.toml requirements-dev.lock
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements-dev.lock
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

fmus: $(FMUS) $(NATIVE_FMUS)

$(FMUS) &: $(STAMP) $(FMU_SOURCES)
	$(PY) -m fmus.build --out $(FMU_DIR)

$(NATIVE_FMUS) &: $(STAMP) $(NATIVE_SOURCES)
	$(PY) -m fmus.native_build --out $(FMU_DIR)/native

demo: fmus
	$(VENV)/bin/usv-cosim compare scenarios/case1_line.toml --out results/case1_line
	$(VENV)/bin/usv-cosim compare scenarios/case2_sine.toml --out results/case2_sine

test: fmus
	$(PY) -m pytest -q -n 2 --dist loadgroup --durations=15

bench: fmus
	$(PY) -m benchmarks.run --out benchmarks/RESULTS.md

# resolve the dependencies of pyproject.toml again (add UPGRADE=--upgrade for newer versions)
LOCK := $(VENV)/bin/uv pip compile pyproject.toml --universal --python-version 3.11 --quiet $(UPGRADE)
lock: $(STAMP)
	$(LOCK) -o requirements.lock
	$(LOCK) --extra dev -o requirements-dev.lock

clean:
	rm -rf build results .pytest_cache
