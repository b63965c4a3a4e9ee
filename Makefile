# usv-cosim: `make demo` and `make test` work on a fresh clone with nothing done first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
FMU_DIR := build/fmus
FMUS   := $(FMU_DIR)/USVPlant.fmu $(FMU_DIR)/USVController.fmu
FMU_SOURCES := $(wildcard fmus/*.py fmus/*/*.py controller/*.py) pyproject.toml
NATIVE_MODELS := $(patsubst fmus/c/models/%/,%,$(wildcard fmus/c/models/*/))
NATIVE_FMUS := $(foreach v,fmi2 fmi3,$(foreach m,$(NATIVE_MODELS),$(FMU_DIR)/native/$(v)/$(m).fmu))
NATIVE_SOURCES := $(shell find fmus/c fmus/build -name '*.[ch]' -o -name '*.py') $(wildcard fmus/*.py fmus/*/*.py controller/*.py)

.PHONY: all venv fmus target demo test bench lock clean

all: fmus target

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
	$(PY) -m fmus.build.python --out $(FMU_DIR)

$(NATIVE_FMUS) &: $(STAMP) $(NATIVE_SOURCES)
	$(PY) -m fmus.build.native --out $(FMU_DIR)/native

# usv-target, the DCP slave serving a controller FMU (target/): for this machine, and for aarch64
# where the cross compiler is installed; the FMI headers are fmpy's
TARGET_SOURCES := $(wildcard target/*.c target/*.h)
TARGET_CFLAGS := -std=c11 -O2 -Wall -Wextra -Werror
FMI_HEADERS = $(shell $(PY) -c "import fmpy, pathlib; print(pathlib.Path(fmpy.__file__).parent / 'c-code')")
MACHINE := $(shell uname -m)
TARGETS := build/target/$(MACHINE)/usv-target $(if $(filter-out aarch64,$(MACHINE)),$(if $(shell command -v aarch64-linux-gnu-gcc),build/target/aarch64/usv-target))
target: $(TARGETS)

build/target/$(MACHINE)/usv-target: $(TARGET_SOURCES) $(STAMP)
	mkdir -p $(@D)
	$(CC) $(TARGET_CFLAGS) -I "$(FMI_HEADERS)" -o $@ $(filter %.c,$^) -ldl

ifneq ($(MACHINE),aarch64)
build/target/aarch64/usv-target: $(TARGET_SOURCES) $(STAMP)
	mkdir -p $(@D)
	aarch64-linux-gnu-gcc $(TARGET_CFLAGS) -I "$(FMI_HEADERS)" -o $@ $(filter %.c,$^) -ldl
endif

demo: fmus
	$(VENV)/bin/usv-cosim compare scenarios/case1_line.toml --out results/case1_line
	$(VENV)/bin/usv-cosim compare scenarios/case2_sine.toml --out results/case2_sine

test: fmus target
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
