"""Versioned Arrow schemas of every table the project writes. Each column carries its documentation.

Array columns are Arrow ``binary`` holding raw little-endian, row-major bytes; the field metadata gives
``dtype`` and ``shape`` (symbols: T = ``num_frames``, J = ``num_joints``, N = ``num_vertices``,
F = ``num_faces``, K = ``skin_influences``). The encoding was chosen by measurement
(``benchmarks/bench_shards.py``): binary blobs decode without copies (``numpy.frombuffer``) and scan
5 to 9 times faster than nested ``list<float32>`` columns (measured on 10k clips).

Versioning: ``SCHEMA_VERSION`` is stored in every file's schema metadata. Adding a nullable column is a
minor bump; renaming, removing or changing a column's meaning is a major bump.
"""

from __future__ import annotations

import pyarrow as pa

SCHEMA_VERSION = "1.0"


def _f(
    name: str, typ: pa.DataType, doc: str, nullable: bool = False, dtype: str | None = None, shape: str | None = None
):
    meta = {"doc": doc}
    if dtype:
        meta["dtype"] = dtype
    if shape:
        meta["shape"] = shape
    return pa.field(name, typ, nullable=nullable, metadata=meta)


def _schema(name: str, fields: list[pa.Field]) -> pa.Schema:
    return pa.schema(fields, metadata={"mobjaverse.table": name, "mobjaverse.schema_version": SCHEMA_VERSION})


_SKELETON = [
    _f("num_joints", pa.int32(), "J, number of joints"),
    _f("joint_names", pa.list_(pa.string()), "joint names (may be empty strings; nothing depends on them)"),
    _f("parents", pa.list_(pa.int32()), "parent index per joint, topologically sorted, -1 for the root (index 0)"),
    _f("rest_positions", pa.binary(), "rest global joint positions p, metres, Y up", dtype="float32", shape="J,3"),
    _f(
        "rest_rotations",
        pa.binary(),
        "rest global joint orientations m, unit quaternions (w, x, y, z)",
        dtype="float32",
        shape="J,4",
    ),
    _f("topology_hash", pa.string(), "canonical rooted-tree hash (AHU), independent of joint order and names"),
    _f("rig_hash", pa.string(), "topology plus rest geometry quantised relative to the skeleton's size"),
]

_PROVENANCE = [
    _f("source_path", pa.string(), "path of the source file as given to ingest"),
    _f("source_format", pa.string(), "reader that produced the row: gltf, glb, bvh, mobjaverse_npz, fbx, usd, ..."),
    _f("sha256", pa.string(), "SHA-256 of the source file's bytes"),
    _f("licence", pa.string(), "licence of the source when known", nullable=True),
]

CLIP_SCHEMA = _schema(
    "clips",
    [
        _f("clip_id", pa.string(), "unique clip id, <asset_id>/<index>"),
        _f("asset_id", pa.string(), "the asset (rig, mesh, skin) this clip animates; key into the asset table"),
        *_PROVENANCE[:2],
        _f("clip_name", pa.string(), "the source's name for the animation, or a generated one"),
        _f("fps", pa.float32(), "frames per second of the motion arrays"),
        _f("source_fps", pa.float32(), "frame rate of the source before resampling", nullable=True),
        _f("num_frames", pa.int32(), "T, number of frames"),
        *_SKELETON,
        _f(
            "rotations",
            pa.binary(),
            "local rotations r relative to each joint's rest frame, (w, x, y, z)",
            dtype="float32",
            shape="T,J,4",
        ),
        _f(
            "offsets",
            pa.binary(),
            "elastic offsets o in each joint's rest frame, metres",
            dtype="float32",
            shape="T,J,3",
        ),
        _f(
            "joint_skin_weight",
            pa.binary(),
            "total skin weight per joint over all vertices (zeros without skin)",
            dtype="float32",
            shape="J",
        ),
        *_PROVENANCE[2:],
        _f("category", pa.string(), "one of the eight Mobjaverse categories, when known", nullable=True),
        _f(
            "category_inferred",
            pa.bool_(),
            "true when category was inferred from the skeleton, not metadata",
            nullable=True,
        ),
        _f("category_source", pa.string(), "where the category came from: metadata, vlm or heuristic", nullable=True),
        _f("split", pa.string(), "train, val_seen or val_unseen once the split stage ran", nullable=True),
        _f(
            "source_frames",
            pa.binary(),
            "indices of the source frames kept by static-frame merging",
            nullable=True,
            dtype="int32",
            shape="T",
        ),
        _f("meta_json", pa.string(), "JSON object of further metadata (standardisation applied, ...)", nullable=True),
    ],
)

ASSET_SCHEMA = _schema(
    "assets",
    [
        _f("asset_id", pa.string(), "unique asset id, the first 16 hex digits of sha256 (plus -s<k> per rig)"),
        *_PROVENANCE,
        *_SKELETON,
        _f("num_vertices", pa.int32(), "N, number of mesh vertices (0 without a mesh)"),
        _f("num_faces", pa.int32(), "F, number of triangles"),
        _f("vertices", pa.binary(), "rest-pose vertex positions, metres, Y up", dtype="float32", shape="N,3"),
        _f("faces", pa.binary(), "triangle vertex indices", dtype="int32", shape="F,3"),
        _f("uvs", pa.binary(), "per-vertex texture coordinates", nullable=True, dtype="float32", shape="N,2"),
        _f("skin_influences", pa.int32(), "K, influences per vertex (0 without a skin)"),
        _f("skin_joints", pa.binary(), "joint index of each influence", dtype="int32", shape="N,K"),
        _f(
            "skin_weights",
            pa.binary(),
            "influence weights, rows normalised to sum 1 where non-zero",
            dtype="float32",
            shape="N,K",
        ),
        _f("joint_skin_weight", pa.binary(), "total skin weight per joint", dtype="float32", shape="J"),
        _f(
            "textures",
            pa.list_(
                pa.struct([("name", pa.string()), ("uri", pa.string()), ("mime", pa.string()), ("data", pa.binary())])
            ),
            "images used by the materials: a URI relative to the source, or the embedded bytes",
        ),
        _f("meta_json", pa.string(), "JSON object of further metadata", nullable=True),
    ],
)

DECISIONS_SCHEMA = _schema(
    "decisions",
    [
        _f("item_id", pa.string(), "clip_id, or the source path for file-level decisions"),
        _f("item_kind", pa.string(), "clip or file"),
        _f("stage", pa.string(), "name of the stage that decided"),
        _f("kept", pa.bool_(), "false when the item was dropped"),
        _f("changed", pa.bool_(), "true when the item was kept but modified"),
        _f("reason", pa.string(), "short reason code, such as too_many_joints or static_motion"),
        _f("message", pa.string(), "human-readable detail"),
        _f("metrics", pa.map_(pa.string(), pa.float64()), "numbers behind the decision"),
    ],
)

FAILURES_SCHEMA = _schema(
    "failures",
    [
        _f("source_path", pa.string(), "the file that failed"),
        _f("source_format", pa.string(), "the reader that was tried"),
        _f("reason", pa.string(), "short reason code (IngestError.reason)"),
        _f("message", pa.string(), "human-readable detail"),
        _f("sha256", pa.string(), "SHA-256 of the file when it could be read", nullable=True),
        _f("log_path", pa.string(), "per-asset log of a worker process (Blender), when kept", nullable=True),
    ],
)

SCHEMAS = {"clips": CLIP_SCHEMA, "assets": ASSET_SCHEMA, "decisions": DECISIONS_SCHEMA, "failures": FAILURES_SCHEMA}

VLM_VERDICTS_SCHEMA = _schema(
    "vlm_verdicts",
    [
        _f("clip_id", pa.string(), "the clip judged"),
        _f("judge", pa.string(), "judge kind: offline (heuristic) or openai (an OpenAI-compatible server)"),
        _f("model", pa.string(), "model name the server was asked for, or the heuristic's version"),
        _f("prompt_version", pa.string(), "prompt name and hash (or heuristic thresholds); part of the cache key"),
        _f("label", pa.string(), "dynamic_meaningful, static_or_broken or vlm_unparseable"),
        _f("confidence", pa.float64(), "the judge's confidence in [0, 1]", nullable=True),
        _f("rationale", pa.string(), "the judge's one-sentence reason"),
        _f("category", pa.string(), "body plan the judge named (one of the eight), when it named one", nullable=True),
        _f("raw_answer", pa.string(), "the model's reply text (truncated), for audits", nullable=True),
        _f("attempts", pa.int32(), "answers asked for (a malformed answer is asked again)"),
        _f("elapsed_s", pa.float64(), "seconds spent on this clip, retries included"),
        _f("created_at", pa.timestamp("us", tz="UTC"), "when the verdict was made"),
        _f("metrics", pa.map_(pa.string(), pa.float64()), "numbers behind the verdict (the offline judge's features)"),
    ],
)
SCHEMAS["vlm_verdicts"] = VLM_VERDICTS_SCHEMA


def describe(schema: pa.Schema) -> str:
    """Markdown table of a schema's columns and their documentation."""
    lines = ["| column | type | dtype, shape | doc |", "|---|---|---|---|"]
    for f in schema:
        m = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
        ds = f"{m['dtype']} ({m['shape']})" if "dtype" in m else ""
        null = " (nullable)" if f.nullable else ""
        lines.append(f"| `{f.name}` | {f.type}{null} | {ds} | {m.get('doc', '')} |")
    return "\n".join(lines)


# The manual review's decisions (`mobjaverse review export`), one row per reviewer action.
REVIEWS_SCHEMA = _schema(
    "reviews",
    [
        _f("decision_id", pa.int64(), "row id in the review database, increasing in time"),
        _f("clip_id", pa.string(), "the reviewed clip"),
        _f("reviewer", pa.string(), "name the reviewer signed in with"),
        _f("verdict", pa.string(), "accept, reject or skip"),
        _f("reason", pa.string(), "rejection reason from the configured list", nullable=True),
        _f("note", pa.string(), "the reviewer's note", nullable=True),
        _f("created", pa.timestamp("ms", tz="UTC"), "when the decision was committed"),
        _f(
            "undone",
            pa.timestamp("ms", tz="UTC"),
            "when the reviewer undid it (exported with --all only)",
            nullable=True,
        ),
    ],
)
SCHEMAS["reviews"] = REVIEWS_SCHEMA

# ---- TopoCap stage II: rendered training videos and cached visual features (``topocap render-videos``) ----

VIDEO_SCHEMA = _schema(
    "videos",
    [
        _f("clip_id", pa.string(), "the clip (key into the clip table) whose motion the video shows"),
        _f("video_id", pa.string(), "unique video id, <clip_id>/<render index>"),
        _f("num_frames", pa.int32(), "T, frames (one per motion frame, from the clip's first)"),
        _f("width", pa.int32(), "frame width in pixels"),
        _f("height", pa.int32(), "frame height in pixels"),
        _f("fps", pa.float32(), "frames per second (the clip's)"),
        _f("image_format", pa.string(), "encoding of each frame: png or jpeg"),
        _f("frames", pa.list_(pa.binary()), "the encoded frames, in order"),
        _f(
            "camera",
            pa.string(),
            "JSON: intrinsics (yfov radians, aspect) and the camera-to-world 4x4 per frame "
            "or one for all, in model space (Y up, metres)",
        ),
        _f("render", pa.string(), "JSON: renderer, lighting, background and seed used", nullable=True),
    ],
)

FEATURE_SCHEMA = _schema(
    "features",
    [
        _f("video_id", pa.string(), "the video (key into the videos table) the features were computed from"),
        _f("clip_id", pa.string(), "the clip of that video"),
        _f("encoder", pa.string(), "visual encoder that produced them: builtin or dinov2 (with its folder name)"),
        _f("num_frames", pa.int32(), "T"),
        _f("num_tokens", pa.int32(), "P, patch tokens per frame"),
        _f("dim", pa.int32(), "C, token width"),
        _f("features", pa.binary(), "patch tokens per frame", dtype="float16", shape="T,P,C"),
    ],
)

SCHEMAS["videos"] = VIDEO_SCHEMA
SCHEMAS["features"] = FEATURE_SCHEMA
