# Set-up and every job of the project. `make demo` and `make test` work from a fresh clone.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
BLENDER_VENV := .venv-blender
ASSETS ?= ../shared/assets
OUT ?= out
SRC ?= $(ASSETS)
FPS ?= 30
WORKERS ?= 2
TORCH_VERSION := 2.13.0

.PHONY: install install-blender demo test test-fast journeys bench lint format ingest clean schemas topocap-demo viewer chromium

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==$(TORCH_VERSION)
	@# CPU rendering (the render extra's pyrender on OSMesa) needs Debian's libosmesa6: installed when missing, as root.
	@if ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then \
		if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then apt-get update -qq && apt-get install -y -qq libosmesa6; \
		else echo "libosmesa6 is missing: install it (apt-get install -y libosmesa6) for CPU rendering"; fi; fi
	$(PY) -m pip install -q -e '.[torch,usd,pipeline,render,dev,publish,fbx,storage,sources,review,video,blend,fast]'
	@# pyrender pins PyOpenGL 3.1.0, which cannot load OSMesa or EGL: a second pip command lifts it.
	$(PY) -m pip install -q 'PyOpenGL>=3.1.5'
	touch $@

install: $(VENV)/.installed

# Blender (bpy 5.0.1) needs numpy<2, so its worker processes get their own environment.
$(BLENDER_VENV)/.installed:
	$(PYTHON) -m venv $(BLENDER_VENV)
	$(BLENDER_VENV)/bin/python -m pip install -q --upgrade pip
	$(BLENDER_VENV)/bin/python -m pip install -q 'bpy==5.0.1' 'numpy<2'
	touch $@

install-blender: $(BLENDER_VENV)/.installed

# The Khronos glTF validator (npm package gltf-validator, pinned by package-lock.json); the tests run it on every
# glTF the writers produce. Node and npm come from Debian when missing (as root).
GLTF_VALIDATOR := tools/gltf-validator/node_modules/.installed
$(GLTF_VALIDATOR): tools/gltf-validator/package-lock.json
	@command -v npm >/dev/null || { [ "$$(id -u)" = 0 ] && apt-get update -q && apt-get install -y -q nodejs npm; }
	cd tools/gltf-validator && npm ci --no-audit --no-fund --loglevel=error
	touch $@

.PHONY: install-gltf-validator
install-gltf-validator: $(GLTF_VALIDATOR)

test: install install-blender install-gltf-validator
	$(PY) -m pytest -q -m "not slow" --durations=15

# The journey suite alone (tests/journeys, docs/testing.md): the README's quick start and every path a user takes
# from it, in a plain install and in the full environment. `make test` runs it too.
journeys: install install-blender install-gltf-validator
	$(PY) -m pytest -q tests/journeys --durations=15

test-fast: install
	$(PY) -m pytest -q -x -m "not slow and not blender"

demo: install install-blender
	$(PY) -m mobjaverse_pipelines.demo --assets $(ASSETS) --out demo_out --workers $(WORKERS)

ingest: install install-blender
	$(PY) -m mobjaverse.cli ingest $(SRC) --out $(OUT) --fps $(FPS) --workers $(WORKERS)

bench: install
	$(PY) -m benchmarks.run_all

schemas: install
	$(PY) -m mobjaverse_schemas

LINT_DIRS := mobjaverse pipelines topocap_model schemas tests benchmarks experiments
lint: install
	$(PY) -m ruff check $(LINT_DIRS)
	$(PY) -m ruff format --check $(LINT_DIRS)

format: install
	$(PY) -m ruff format $(LINT_DIRS)

clean:
	rm -rf demo_out bench_out out .pytest_cache

# One target per curation stage, and `make curate` (DATA=ingest folder, CURATED=output folder).
-include pipelines/make.mk

# A small TopoCap model on the demo's curated folder: train for a few CPU minutes, evaluate, retarget.
TOPOCAP_MINUTES ?= 2
topocap-demo: install
	@test -d demo_out/curated/clips || $(MAKE) demo
	$(PY) -m topocap_model.cli train cvae --data demo_out/curated --config experiments/configs/real_motion.yaml --out demo_out/topocap --minutes $(TOPOCAP_MINUTES) --quiet
	$(PY) -m topocap_model.cli eval cvae --data demo_out/curated --checkpoint demo_out/topocap/final.pt --split all --groups
	$(PY) -m topocap_model.cli retarget --checkpoint demo_out/topocap/final.pt --data demo_out/curated --source 0 --target -1 --out demo_out/retarget

# The in-page 3D player (mobjaverse/viewer): three.js and esbuild from npm with the lock file, bundled into
# mobjaverse/viewer/static/player.js (not committed). Needs Node 20 and npm; nothing is fetched at run time.
VIEWER := mobjaverse/viewer
$(VIEWER)/static/player.js: $(VIEWER)/package-lock.json $(VIEWER)/package.json $(VIEWER)/src/player.js
	cd $(VIEWER) && npm ci --no-audit --no-fund --loglevel=error && npm run --silent build
viewer: $(VIEWER)/static/player.js

# The review app's browser tests drive Debian's chromium through Playwright (never `playwright install`).
chromium:
	@command -v chromium >/dev/null || { if [ "$$(id -u)" = 0 ]; then apt-get update -qq && \
		apt-get install -y -qq chromium chromium-driver; else echo "chromium missing: apt-get install chromium \
		chromium-driver (as root) for the browser tests"; fi; }

install: viewer chromium
