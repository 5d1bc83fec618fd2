"""``topocap``: train and evaluate the registered models (the stage-I Graph CVAE, the stage-II flow model), render
training videos, animate a rig from a video, and retarget clips between skeletons.

topocap train cvae|flow --data DIR|URL [--config CONFIG] [--out RUN] [--resume] [--steps N] [--minutes M] [--threads N]
              [KEY=VALUE ...]
topocap eval cvae|flow --data DIR|URL --checkpoint RUN|WEIGHTS|CKPT [--split S|all ...] [--window W] [--groups]
             [--per-clip FILE.csv] [MODEL OPTIONS]
topocap render-videos --data DIR [--size 128] [--videos-per-clip 1] [--seed 0] [--assets DIR] [--overwrite]
topocap features --data DIR --encoder dinov2 --encoder-path LOCAL_DIR [--grid 4] [--image-size 224] [--overwrite]
topocap animate --video VIDEO_OR_FRAME_DIR --rig RIG --out OUT.glb --checkpoint RUN [--bvh OUT.bvh] [--compare OUT.mp4]
                [--camera-azimuth DEG]
topocap retarget --checkpoint CKPT --source CLIP --target RIG --out OUT [--data DIR] [--target-data DIR]
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace
from pathlib import Path

from mobjaverse import cliutil
from mobjaverse_schemas import layout

from . import registry

log = logging.getLogger("topocap")
#: ``--split all``: every clip of the folder, whatever its split column says.
ALL = "all"


def _config_path(name: str) -> Path:
    """A config file path, or the name of a packaged config (``smoke``, ``small``, ...)."""
    p = Path(name)
    if p.is_file():
        return p
    packaged = Path(__file__).parent / "configs" / f"{name.removesuffix('.yaml')}.yaml"
    if packaged.is_file():
        return packaged
    raise cliutil.UserError(f"config {name!r} is neither a file nor a packaged config")


def _dataset(location: str) -> str:
    """``location`` when it is a dataset folder (a local one with a clip table, or a URL on object storage whose
    clip table can be listed); else a UserError naming it."""
    from mobjaverse import storage

    if not storage.is_remote(location):
        cliutil.dataset_dir(location)
        return location
    from mobjaverse.shards import shard_files

    try:
        found = shard_files(location, "clips")
    except (OSError, ValueError) as e:
        raise cliutil.UserError(f"dataset {location}: cannot be listed ({e})") from None
    if not found:
        raise cliutil.UserError(
            f"dataset {location} holds no clips table (clips/*.parquet): is it the output of ingest?"
        )
    return location


def _train(a) -> int:
    from .train import load_config, train

    _dataset(a.data)
    mcfg, tcfg = load_config(_config_path(a.config) if a.config else None, a.model, a.overrides)
    if a.steps is not None:
        tcfg = replace(tcfg, steps=a.steps)
    if a.minutes is not None:
        tcfg = replace(tcfg, max_minutes=a.minutes)
    out = a.out or f"runs/{a.model}"
    final = train(a.data, mcfg, tcfg, out, resume=a.resume, device=a.device, progress=not a.quiet, model_name=a.model)
    print(f"checkpoint: {final}")
    print(f"weights: {Path(out) / 'model.safetensors'}")
    return 0


def _eval(a) -> int:
    from .checkpoint import load_model
    from .evaluate import available_splits, format_table
    from .spec import EvalOptions

    spec = registry.get(a.model)
    model, state = load_model(a.checkpoint, use_ema=not a.no_ema, map_location=a.device)
    if state["model_name"] != a.model:
        raise ValueError(f"{a.checkpoint}: holds a {state['model_name']} model, not {a.model}")
    model.to(a.device)
    _dataset(a.data)
    present = available_splits(a.data)
    splits = a.split or present
    if not splits:
        raise cliutil.UserError(f"{a.data} has no val_seen/val_unseen clips; pass --split")
    _check_splits(a.data, a.split)
    splits = [None if s == ALL else s for s in splits]
    window = None if a.window == 0 else (a.window or state["train_config"].get("window", 64))
    options = EvalOptions(
        window=window,
        batch_size=a.batch_size,
        device=a.device,
        baselines=not a.no_baselines,
        groups=a.groups,
        per_clip=a.per_clip is not None,
        extra={k: getattr(a, k) for k in a.model_options},
    )
    rows = []
    for s in splits:
        rows += spec.evaluate(model, a.data, s, options)
    for asked, key, option in ((a.groups, "group", "--groups"), (a.per_clip is not None, "clip_id", "--per-clip")):
        if asked and rows and not any(key in r for r in rows):
            raise cliutil.UserError(f"{option}: the {a.model} model's evaluation gives no rows per {key}")
    if a.per_clip is not None:
        clips = [r for r in rows if "clip_id" in r]
        rows = [r for r in rows if "clip_id" not in r]
        _write_csv(a.per_clip, clips)
    if a.json:
        cliutil.print_json(rows)
        return 0
    print(format_table(rows))
    return 0


def _write_csv(path: str, rows: list[dict]) -> None:
    """``rows`` as a CSV file at ``path``, written atomically (a temporary file renamed)."""
    import csv
    import os

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, out)
    log.info("per-clip metrics of %d clip rows: %s", len(rows), out)


def _retarget(a) -> int:
    from mobjaverse.writers.export import clip_asset, in_units

    from .checkpoint import load_model
    from .retarget import find_clip, retarget, write_outputs

    if a.data is None and a.target_data is None:
        raise cliutil.UserError("retarget: give --data (and optionally --target-data)")
    for d in (a.data, a.target_data):
        if d is not None:
            _dataset(d)
    model, _ = load_model(a.checkpoint, map_location="cpu")
    source = find_clip(a.data or a.target_data, a.source)
    target = find_clip(a.target_data or a.data, a.target)
    clip = retarget(model, source, target, ground=not a.no_ground)
    if a.units == "cm":
        raise cliutil.UserError("retarget writes glTF too, whose lengths are metres: --units cm is for export")
    asset = clip_asset(a.target_data or a.data, in_units(target, a.units)[0])
    paths = write_outputs(clip, a.out, asset=asset, units=a.units)
    print(
        f"retargeted {source.clip_id} ({source.skeleton.num_joints} joints) onto {target.clip_id} "
        f"({target.skeleton.num_joints} joints): " + ", ".join(f"{k}={v}" for k, v in paths.items())
    )
    return 0


def _check_splits(data, wanted: list[str] | None) -> None:
    """An unknown ``--split`` is a user error naming the splits the clip table holds."""
    wanted = [s for s in wanted or () if s != ALL]
    if not wanted:
        return
    from mobjaverse.shards import ShardReader

    have = {s for s in ShardReader(data, "clips", columns=["split"]).read_column("split").to_pylist() if s}
    unknown = [s for s in wanted if s not in have]
    if unknown:
        raise cliutil.UserError(f"unknown split(s) {unknown}: {data} has {sorted(have) or 'no splits'}")


def _render_videos(a) -> int:
    from .videos import VideoSettings, look_fields, render_videos

    try:
        settings = VideoSettings(
            size=a.size,
            videos_per_clip=a.videos_per_clip,
            max_frames=a.max_frames,
            seed=a.seed,
            image_format=a.image_format,
            **look_fields(a),
        )
    except ValueError as e:
        raise cliutil.UserError(str(e)) from None
    s = render_videos(
        a.data,
        settings,
        backend=a.backend,
        assets_dir=a.assets,
        split=a.split,
        limit=a.limit,
        clips_per_shard=a.clips_per_shard,
        progress=not a.quiet,
        overwrite=a.overwrite,
    )
    print(f"videos written {s.written}, tasks already done {s.skipped_tasks}, failed {len(s.failed)}")
    for k, msg in sorted(s.failed.items()):
        print(f"  {k}: {msg}")
    return 0


def _features(a) -> int:
    from .table_tasks import folder_identity
    from .visual import build_encoder
    from .visual.cache import cache_features

    enc = build_encoder(a.encoder, a.grid, path=a.encoder_path)
    if not enc.frozen:
        raise ValueError(f"encoder {a.encoder!r} is trained with the flow model; only frozen encoders are cached")
    name = f"{a.encoder}:{Path(a.encoder_path).name}" if a.encoder_path else a.encoder
    identity = {"encoder": a.encoder, "grid": a.grid, "weights": folder_identity(a.encoder_path)}
    n = cache_features(
        a.data,
        enc,
        name,
        a.image_size,
        batch_frames=a.batch_frames,
        videos_per_shard=a.videos_per_shard,
        device=a.device,
        progress=not a.quiet,
        identity=identity,
        overwrite=a.overwrite,
    )
    print(f"features of {n} videos written to {layout.table_dir(a.data, layout.FEATURES)}")
    return 0


def _animate(a) -> int:
    from .animate import animate

    paths, _ = animate(
        a.video,
        a.rig,
        a.out,
        a.checkpoint,
        bvh=a.bvh,
        compare=a.compare,
        stride=a.stride,
        steps=a.sample_steps,
        method=a.sampler,
        seed=a.seed,
        fps=a.fps,
        max_frames=a.max_frames,
        progress=not a.quiet,
        camera_azimuth_deg=a.camera_azimuth,
        temperature=a.temperature,
        units=a.units,
    )
    print(", ".join(f"{k}={v}" for k, v in paths.items()))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = cliutil.Parser(prog="topocap", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    cliutil.add_version(p)
    cliutil.add_verbosity(p, top=True)
    sub = p.add_subparsers(dest="command", required=True)
    for add in (_add_train, _add_eval, _add_render_videos, _add_features, _add_animate, _add_retarget):
        add(sub)
    return p


def _per_model(sub, command: str, help: str, description: str):
    """The ``command`` parser with one subparser per registered model (``topocap COMMAND MODEL ...``); yields
    ``(parser, spec)`` for each so that the caller adds the options every model takes (``spec`` is None for a
    model whose modules cannot be imported here)."""
    c = sub.add_parser(command, help=help, description=description)
    cliutil.add_verbosity(c)  # ``topocap eval -v MODEL ...`` as well as ``topocap eval MODEL -v ...``
    models = c.add_subparsers(dest="model", required=True, metavar="MODEL", title="models")
    for name in registry.names():
        try:
            spec = registry.get(name)
        except ImportError:  # the model needs an extra (torch): running the command then names it, in one line
            spec = None
        yield models.add_parser(name, help=f"{command} the {name} model"), spec


def _add_train(sub) -> None:
    for t, _ in _per_model(sub, "train", "train a model", "Train a registered model on a curated dataset."):
        t.add_argument("--data", required=True, help="curated shard folder or URL (clips/*.parquet)")
        t.add_argument("--config", help="YAML config file or packaged name (smoke, small, flow_smoke, flow_small)")
        t.add_argument("--out", help="run folder (checkpoints, weights, log.csv; default runs/MODEL)")
        t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
        t.add_argument("--steps", type=cliutil.positive_int, help="override train.steps")
        t.add_argument("--minutes", type=cliutil.positive_float, help="override train.max_minutes")
        t.add_argument("--device", default=None)
        _threads_option(t)
        cliutil.add_verbosity(t)
        t.add_argument(
            "overrides",
            nargs="*",
            metavar="KEY=VALUE",
            help="config overrides after the file: model.dim=64 train.lr=1e-3 (or a bare unique key)",
        )
        t.set_defaults(func=_train)


def _add_eval(sub) -> None:
    for e, spec in _per_model(sub, "eval", "evaluate a checkpoint per split", "Evaluate a checkpoint per split."):
        e.add_argument("--data", required=True, help="curated shard folder or URL")
        e.add_argument("--checkpoint", required=True)
        e.add_argument(
            "--split",
            action="append",
            help="split(s) to evaluate (default val_seen, val_unseen); 'all': every clip, whatever its split",
        )
        e.add_argument(
            "--groups",
            action="store_true",
            help="also rows per clip group: humans (mocap BVH), animals, robots/props, generated",
        )
        e.add_argument(
            "--per-clip", metavar="FILE.csv", help="write one row per clip and predictor (metrics, asset, rig, group)"
        )
        e.add_argument(
            "--window", type=int, default=None, help="frames per clip (default: the training window; 0: whole clips)"
        )
        e.add_argument("--batch-size", type=cliutil.positive_int, default=16)
        _threads_option(e)
        e.add_argument("--no-ema", action="store_true", help="use the raw weights, not the EMA")
        before = {a.dest for a in e._actions}
        if spec is not None and spec.add_eval_arguments is not None:
            spec.add_eval_arguments(e.add_argument_group(f"{spec.name} options"))
        own = [a.dest for a in e._actions if a.dest not in before]
        e.add_argument("--no-baselines", action="store_true", help="omit the rest-pose and first-frame-held rows")
        e.add_argument("--device", default="cpu")
        cliutil.add_json(e)
        cliutil.add_verbosity(e)
        e.set_defaults(func=_eval, model_options=own)


def _add_render_videos(sub) -> None:
    v = sub.add_parser("render-videos", help="render the clips of a dataset into training videos (videos/ table)")
    v.add_argument("--data", required=True, help="dataset folder (clips/, and assets/ for meshes)")
    v.add_argument("--assets", help="another folder whose asset table has the meshes (e.g. the ingest output)")
    v.add_argument("--size", type=int, default=128, help="square frame size in pixels")
    v.add_argument("--videos-per-clip", type=int, default=1, help="videos per clip, each from a random camera")
    v.add_argument("--max-frames", type=int, default=256, help="frames rendered from each clip's first")
    v.add_argument("--seed", type=int, default=0, help="seed of the cameras and colours")
    v.add_argument("--image-format", choices=["png", "jpeg"], default="png")
    from .videos import add_look_arguments  # (numpy only; the renderer is imported when a video is drawn)

    add_look_arguments(v)
    v.add_argument("--backend", default="pyrender", help="render backend (pyrender or workbench)")
    v.add_argument("--split", help="only clips of this split")
    v.add_argument("--limit", type=int, help="at most this many clips")
    v.add_argument("--clips-per-shard", type=int, default=64, help="clips per resumable task (one shard each)")
    _overwrite_option(v, "videos")
    cliutil.add_verbosity(v)
    v.set_defaults(func=_render_videos)


def _add_features(sub) -> None:
    f = sub.add_parser("features", help="cache a frozen visual encoder's tokens of every video (features/ table)")
    f.add_argument("--data", required=True, help="dataset folder with a videos/ table")
    f.add_argument("--encoder", default="dinov2", choices=["dinov2"], help="frozen encoder")
    f.add_argument("--encoder-path", required=True, help="local checkpoint folder of the backbone")
    f.add_argument("--grid", type=int, default=4, help="tokens per side after pooling (must match model.grid)")
    f.add_argument("--image-size", type=int, default=224, help="frame size fed to the encoder (model.image_size)")
    f.add_argument("--batch-frames", type=int, default=64)
    f.add_argument("--videos-per-shard", type=int, default=64, help="videos per resumable task (one shard each)")
    f.add_argument("--device", default="cpu")
    _overwrite_option(f, "features")
    cliutil.add_verbosity(f)
    f.set_defaults(func=_features)


def _add_animate(sub) -> None:
    n = sub.add_parser("animate", help="animate a rig from a video (encoder, flow model, CVAE decoder; CPU)")
    n.add_argument("--video", required=True, help="video file or folder of frames (sorted by name)")
    n.add_argument("--rig", required=True, help="rigged character: any file mobjaverse ingest reads")
    n.add_argument("--out", required=True, help="output .glb (a copy of a glTF rig with a new animation)")
    n.add_argument("--checkpoint", required=True, help="flow run folder or model.safetensors")
    n.add_argument("--bvh", help="also write the motion as BVH")
    n.add_argument(
        "--units",
        choices=["source", "metres", "m", "cm"],
        default="source",
        help="BVH lengths: source (the rig file's unit; default), metres or cm; the glTF is in metres",
    )
    n.add_argument("--compare", help="also write an MP4 of the input beside the animated rig")
    n.add_argument("--stride", type=int, default=1, help="use every STRIDE-th frame as evidence (sparse keyframes)")
    n.add_argument("--sampler", choices=["euler", "heun"], help="ODE sampler (default: the config's)")
    n.add_argument("--sample-steps", type=int, help="sampler steps (default: the config's)")
    n.add_argument(
        "--temperature",
        type=float,
        metavar="T",
        help="sampling temperature (default: the config's, 1); 0 gives the deterministic best guess",
    )
    n.add_argument("--seed", type=int, default=0)
    n.add_argument("--fps", type=float, help="frame rate (default: the video's; 30 for a folder)")
    n.add_argument("--max-frames", type=int, default=2000)
    _threads_option(n)
    n.add_argument(
        "--camera-azimuth",
        type=float,
        default=0.0,
        metavar="DEG",
        help="where the camera stood around the character, degrees from +Z towards +X (0: in front of a "
        "character facing +Z); the motion's travel is read relative to it",
    )
    cliutil.add_verbosity(n)
    n.set_defaults(func=_animate)


def _add_retarget(sub) -> None:
    r = sub.add_parser("retarget", help="decode a clip's motion on another skeleton")
    r.add_argument("--checkpoint", required=True)
    r.add_argument("--source", required=True, help="source clip id or position in --data")
    r.add_argument("--target", required=True, help="target rig: clip id or position in --target-data (or --data)")
    r.add_argument("--out", required=True, help="output folder (clips/ shard, retarget.bvh, retarget.glb)")
    r.add_argument("--data", help="shard folder of the source (and target) clips")
    r.add_argument("--target-data", help="shard folder of the target rig, when different")
    r.add_argument(
        "--units",
        choices=["source", "metres", "m", "standardised"],
        default="source",
        help="space of retarget.bvh/.glb: source (the target's source placement, BVH in its unit; default), "
        "metres, or standardised (as the curated clips are stored)",
    )
    r.add_argument(
        "--no-ground",
        action="store_true",
        help="keep the decoded root height even where the lowest joint goes below the target's rest floor",
    )
    cliutil.add_verbosity(r)
    r.set_defaults(func=_retarget)


def _overwrite_option(p: argparse.ArgumentParser, table: str) -> None:
    p.add_argument(
        "--overwrite",
        action="store_true",
        help=f"replace a {table}/ table made with other options or from another input (once the new one is "
        "complete); without it such a table is refused",
    )


def _threads_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--threads",
        type=cliutil.positive_int,
        metavar="N",
        help="torch CPU threads (default: torch's, one per core); give 1 to each of several runs that "
        "share the machine, or they slow each other down many times over; 1 is also faster for "
        "smoke-sized models, whose ops are too small to split",
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()

    def parse(argv):
        a, extra = parser.parse_known_args(argv)
        # KEY=VALUE overrides may come anywhere after the model name (argparse only takes them before options)
        if extra and not (hasattr(a, "overrides") and all("=" in x and not x.startswith("-") for x in extra)):
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        if extra:
            a.overrides = [*(a.overrides or []), *extra]
        if getattr(a, "threads", None) is not None:  # before any torch work of the command
            try:
                import torch
            except ImportError:  # the command itself then names the extra, in one line
                return a
            torch.set_num_threads(a.threads)
        return a

    return cliutil.run("topocap", parser, argv, parse=parse)


if __name__ == "__main__":
    sys.exit(main())
