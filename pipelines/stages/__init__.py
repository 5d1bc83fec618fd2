"""The stages, by config name: the one place a stage is registered. Each module documents its reason codes.

The registry's order is the default curation pipeline's, and each stage's options default to its own
dataclass fields (:mod:`mobjaverse_pipelines.config`); a config file names only what it changes
(``pipelines/configs/default.yaml``), and ``python -m mobjaverse_pipelines config`` prints the whole resolved pipeline.
The make targets (``pipelines/make.mk``) are generated from this file too, read without importing the package:
keep it free of imports.
"""

#: config name -> "module:class" (imported on use, so a worker loads only what it runs), in pipeline order
REGISTRY: dict[str, str] = {
    # the paper's Sec. 3.1 stage 1 (kinematic-tree validation) and stage 2 (motion standardisation); pruning
    # comes before the collapse, since pruning control bones can expose a pseudo-root
    "validate_tree": "mobjaverse_pipelines.stages.validate_tree:ValidateTree",
    "prune_zero_weight_leaves": "mobjaverse_pipelines.stages.prune:PruneZeroWeightLeaves",
    "collapse_pseudo_roots": "mobjaverse_pipelines.stages.collapse:CollapsePseudoRoots",
    "merge_static_frames": "mobjaverse_pipelines.stages.merge_static:MergeStaticFrames",
    "standardise": "mobjaverse_pipelines.stages.standardise:Standardise",
    # stage 3: renders K views x M frames and asks a judge (docs/vlm.md); categories reads the label it named
    "vlm_filter": "mobjaverse_pipelines.stages.vlm_filter:VlmFilter",
    "categories": "mobjaverse_pipelines.stages.categories:Categories",
    "check_scale": "mobjaverse_pipelines.stages.check_scale:CheckScale",
    "dedupe": "mobjaverse_pipelines.stages.dedupe:Dedupe",
    # stage 4: the decisions of `mobjaverse review CURATED` (docs/review.md); the split comes after it, so it is
    # planned over the clips reviewers kept and a rejection can never empty a split the data can fill
    "manual_review": "mobjaverse_pipelines.stages.manual_review:ManualReview",
    "split": "mobjaverse_pipelines.stages.split:Split",
    # stage 5: a texture for assets whose texture is missing or poor; then previews (docs/render.md) and stats
    "bind_textures": "mobjaverse_pipelines.stages.bind_textures:BindTextures",
    "render": "mobjaverse_pipelines.stages.render:RenderPreviews",
    "stats": "mobjaverse_pipelines.stages.stats:Stats",
}
#: the default pipeline: the stages registered above, in that order (a stage added to REGISTRY later, by a
#: plugin or a test, runs only where a config names it)
DEFAULT_STAGES: tuple[str, ...] = tuple(REGISTRY)
