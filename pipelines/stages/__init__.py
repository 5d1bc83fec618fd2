"""The stages, by config name. Each module documents its reason codes."""

#: config name -> "module:class" (imported on use, so a worker loads only what it runs)
REGISTRY: dict[str, str] = {
    "validate_tree": "pipelines.stages.validate_tree:ValidateTree",
    "prune_zero_weight_leaves": "pipelines.stages.prune:PruneZeroWeightLeaves",
    "collapse_pseudo_roots": "pipelines.stages.collapse:CollapsePseudoRoots",
    "merge_static_frames": "pipelines.stages.merge_static:MergeStaticFrames",
    "standardise": "pipelines.stages.standardise:Standardise",
    "categories": "pipelines.stages.categories:Categories",
    "dedupe": "pipelines.stages.dedupe:Dedupe",
    "split": "pipelines.stages.split:Split",
    "stats": "pipelines.stages.stats:Stats",
}
# Rendering-based stages (issue 9): the VLM filter, texture binding and the per-clip previews.
REGISTRY["vlm_filter"] = "pipelines.stages.vlm_filter:VlmFilter"
REGISTRY["bind_textures"] = "pipelines.stages.bind_textures:BindTextures"
REGISTRY["render"] = "pipelines.stages.render:RenderPreviews"
