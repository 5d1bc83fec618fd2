# Curation targets, included by the top-level Makefile. DATA is the ingest output, CURATED the curated folder.
# `make curate` runs every stage (resuming a killed run); `make <stage>` runs one stage, once those before it are done.
PY ?= .venv/bin/python
DATA ?= out
CURATED ?= curated
PIPELINE_CONFIG ?= pipelines/configs/default.yaml
PIPELINE_WORKERS ?= $(if $(WORKERS),$(WORKERS),2)
# e.g. SCHEDULER=local (a dask LocalCluster) or SCHEDULER=tcp://host:8786
SCHEDULER ?=
PIPELINE_RUN = $(PY) -m pipelines run --config $(PIPELINE_CONFIG) --input $(DATA) --output $(CURATED) \
	--workers $(PIPELINE_WORKERS) $(if $(SCHEDULER),--scheduler $(SCHEDULER))
PIPELINE_STAGES := validate_tree prune_zero_weight_leaves collapse_pseudo_roots merge_static_frames standardise \
	categories dedupe split stats
# The rendering stages (docs/render.md, docs/vlm.md): `make render`, `make vlm-filter`, `make bind-textures`.
PIPELINE_STAGES += vlm_filter bind_textures render
.PHONY: vlm-filter bind-textures
vlm-filter: vlm_filter
bind-textures: bind_textures

.PHONY: curate report $(PIPELINE_STAGES)

curate: install
	$(PIPELINE_RUN)
	$(PY) -m pipelines report $(CURATED)

report: install
	$(PY) -m pipelines report $(CURATED)

$(PIPELINE_STAGES): install
	$(PIPELINE_RUN) --only $@
