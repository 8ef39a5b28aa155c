# turbid3d: `make demo` and `make test` do all the set-up on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
T3D    := $(VENV)/bin/turbid3d
STAMP  := $(VENV)/.installed

DEMO_RIG   := configs/rig_demo.yaml
DEMO_SCENE := configs/scene_default.yaml
DEMO_OUT   ?= demo_out

.PHONY: all install demo test test-fast bench clean

all: test

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# The whole pipeline on the bundled demo rig and scene (see README "Demo").
demo: $(STAMP)
	$(MAKE) --no-print-directory $(if $(filter -j%,$(MAKEFLAGS)),,-j2) -f demo.mk \
		T3D=$(abspath $(T3D)) OUT=$(DEMO_OUT) \
		RIG=$(DEMO_RIG) SCENE=$(DEMO_SCENE)

test: $(STAMP)
	$(PY) -m pytest -q

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

bench: $(STAMP)
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(DEMO_OUT) .pytest_cache
