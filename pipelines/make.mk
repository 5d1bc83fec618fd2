# Curation targets, included by the top-level Makefile. DATA is the ingest output, CURATED the curated folder.
# `make curate` runs every stage (resuming a killed run); `make <stage>` runs one stage, once those before it are done.
PY ?= .venv/bin/python
PYTHON ?= python3
DATA ?= out
CURATED ?= curated
PIPELINE_CONFIG ?= pipelines/configs/default.yaml
PIPELINE_WORKERS ?= $(if $(WORKERS),$(WORKERS),2)
# e.g. SCHEDULER=local (a dask LocalCluster) or SCHEDULER=tcp://host:8786
SCHEDULER ?=
PIPELINE_RUN = $(PY) -m mobjaverse_pipelines run --config $(PIPELINE_CONFIG) --input $(DATA) --output $(CURATED) \
	--workers $(PIPELINE_WORKERS) $(if $(SCHEDULER),--scheduler $(SCHEDULER))
# One target per registered stage, generated from pipelines/stages/__init__.py's REGISTRY (read without importing
# the package, so it works before `make install`); `python -m mobjaverse_pipelines stages` prints the same list.
PIPELINE_STAGES := $(shell $(PYTHON) -c "import runpy; print(' '.join(runpy.run_path('pipelines/stages/__init__.py')['REGISTRY']))")
# The rendering stages (docs/render.md, docs/vlm.md) also answer to `make vlm-filter` and `make bind-textures`.
.PHONY: vlm-filter bind-textures
vlm-filter: vlm_filter
bind-textures: bind_textures

.PHONY: curate report $(PIPELINE_STAGES)

curate: install
	$(PIPELINE_RUN)
	$(PY) -m mobjaverse_pipelines report $(CURATED)

report: install
	$(PY) -m mobjaverse_pipelines report $(CURATED)

$(PIPELINE_STAGES): install
	$(PIPELINE_RUN) --only $@
