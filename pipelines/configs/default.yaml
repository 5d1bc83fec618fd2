# The default curation pipeline: the paper's Sec. 3.1 stages 1 and 2, the VLM filter (stage 3), then dedupe,
# categories, splits, texture binding (stage 5), previews and stats.
# Every option is documented in the stage's module (pipelines/stages/<module>.py) and in docs/pipeline.md.
description: Mobjaverse curation (kinematic-tree validation, motion standardisation, splits, statistics)
rows_per_task: 256            # a task is a run of row groups of one shard holding at least this many clips
stages:
  - stage: validate_tree
    min_joints: 2             # the paper's J in [2, 128]
    max_joints: 128
    unit_tolerance: 0.01      # |norm - 1| above this: not_unit_quaternion (dropped); below: renormalised
    report_drift: 1.0e-5      # renormalisation above this is logged as a change
  - stage: prune_zero_weight_leaves   # before the collapse: pruning control bones can expose a pseudo-root
    weight_epsilon: 1.0e-4
    no_skin: keep_all         # keep_all | prune_end_sites_only | drop, for clips without any skin
    min_joints: 2
  - stage: collapse_pseudo_roots
    weight_epsilon: 1.0e-4
    rot_tol: 1.0e-4           # radians: "constant over the clip"
    pos_tol: 1.0e-5           # fraction of the skeleton's extent
    min_joints: 2
    interior: true            # also unskinned single-child joints inside skinned trees (motion refit by IK)
  - stage: merge_static_frames
    pos_tol: 2.0e-3           # fraction of the rest extent a joint must move to count as motion
    rot_tol: 2.0e-3           # radians
    min_frames: 4             # fewer moving frames: static_motion
    min_range: 0.01           # static_motion when no joint moves more than this fraction of the extent ...
    min_rotation: 0.05        # ... and none turns more than this (radians) from its first-frame orientation
  - stage: standardise
    bbox: joints              # joints | mesh (skinned mesh of the asset, over all frames)
    heading: auto             # auto | trajectory | root | none
    min_travel: 0.1
  - stage: vlm_filter        # the paper's stage 3: renders K views x M frames and asks a judge (docs/vlm.md)
    judge: offline            # offline (a documented heuristic) | openai (any OpenAI-compatible server)
    judge_options: {}         # openai: base_url, model, api_key_env, concurrency, timeout_s, request_budget, ...
    views: 3                  # small renders are enough for the offline judge; use 4 x 4 at 256+ px for a real VLM
    frames: 4
    size: 128
    backend: pyrender         # pyrender (OSMesa on CPU, EGL on GPU) | workbench (Blender)
    min_drop_confidence: 0.0  # static_or_broken verdicts below this confidence are kept and sent to review
  - stage: categories        # a documented heuristic where metadata has no label: see pipelines/stages/categories.py
    ground_tol: 0.15          # leaves this close to the lowest joint (fraction of extent) are feet
    foot_span: 3              # feet this few bones apart are one foot
    wing_ratio: 1.5
    flat_ratio: 0.35
    min_chain: 5
  - stage: dedupe
    tolerance: 1.0e-3
  - stage: split
    val_fraction: 0.05        # half val_seen, half val_unseen
    seed: 0
    min_per_split: 1
  - stage: bind_textures     # the paper's stage 5: a texture for assets whose texture is missing or poor
    binder: procedural        # procedural (per-part colours from the skin weights) | http (a service)
    binder_options: {}        # http: endpoint, model, api_key_env, timeout_s, max_retries
    min_side: 64              # textures smaller than this (pixels) are poor
    flat_std: 2.0             # ... and so are single flat colours
  - stage: render            # previews of every curated clip: <curated>/renders/<clip>/ (docs/render.md)
    views: 2
    frames: 6
    size: 160
    video: gif                # gif | mp4 (H.264 through imageio-ffmpeg) | none
  - stage: stats
    plots: true
