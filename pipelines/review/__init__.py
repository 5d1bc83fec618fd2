"""The manual review queue (stage 4): a web app where several reviewers accept or reject clips at once.

``mobjaverse review DATASET`` serves it (:mod:`.cli`); decisions live in SQLite (:mod:`.db`) beside the
dataset and flow back through the ``manual_review`` stage (:mod:`mobjaverse_pipelines.stages.manual_review`).
See docs/review.md.
"""
