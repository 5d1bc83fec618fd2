# The default curation pipeline. Its stages and their order come from the stage registry
# (pipelines/stages/__init__.py), each stage's options from the stage itself (its dataclass fields, documented
# in pipelines/stages/<module>.py and docs/pipeline.md). This file holds only what differs from those defaults;
# `python -m mobjaverse_pipelines config` prints the whole pipeline with every option (docs/pipeline.md, "Configs").
description: Mobjaverse curation (kinematic-tree validation, motion standardisation, splits, statistics)
options:
  vlm_filter:       # small renders are enough for the offline judge; use 4 x 4 at 256+ px for a real VLM
    views: 3
    size: 128
  render:           # previews of every curated clip: front, three-quarter and back; small GIFs (mp4 needs imageio-ffmpeg)
    views: 3
    frames: 6
    size: 160
    video: gif
