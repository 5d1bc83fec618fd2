"""The paper's Table 4 at small scale: the flow model per split and keyframe stride, against the baselines.

    python -m experiments.flow_results --data DIR [--generate] [--cvae-minutes 10] [--flow-minutes 10]
                                                     [--videos-per-clip 1] [--window-clips FRAMES] [--more-clips N]
                                                     [--capsule-radius EXTENTS] [--supersample K] [--fill LO HI]

Steps, each skipped when its output exists (so a rerun resumes): generated clips (``--generate``), the
CVAE (``--cvae-config``, default ``small``) and its reconstruction table with the baselines, the training
videos (``topocap render-videos``: ``--videos-per-clip`` random cameras per clip, default 1; with
``--window-clips FRAMES`` of the clips cut into windows first, :func:`.synthetic_data.cut_into_windows`, so
that every video is framed on its window; with ``--more-clips N`` the flow model also trains on videos of N
more generated clips of every training tree, :func:`mobjaverse.synthetic.topologies.write_more_of_topologies`,
cut and rendered the same way under seeds of their own, while the CVAE and every table keep the dataset's clips;
every render takes the look options of ``topocap render-videos``: ``--capsule-radius``, ``--supersample``,
``--fill``), the flow model on the videos (``--flow-config``, default ``flow_small``, with the CVAE frozen),
and its table on ``val_seen`` and ``val_unseen`` at strides 1, 4 and 8, sampled at temperature 1 and 0 (the
deterministic sample; ``flow T=0`` rows), with the regression head's rows when it has one (``model.w_aux``).
``OUT/results.md`` holds both tables and ``OUT/results.json`` the rows. The same command runs on a GPU machine
unchanged (the training loop picks CUDA when there is one).
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from pathlib import Path

from topocap_model.evaluate import available_splits, evaluate, evaluate_flow, format_table
from topocap_model.videos import add_look_arguments, look_fields

from . import cli_common

log = logging.getLogger(__name__)
_config = cli_common.config_path


def run(
    data: Path,
    out: Path,
    cvae_minutes: float,
    flow_minutes: float,
    cvae_config: str,
    flow_config: str,
    size: int,
    seed: int,
    overrides: list[str],
    videos_per_clip: int = 1,
    window_clips: int | None = None,
    more_clips: int = 0,
    video: dict | None = None,
) -> str:
    """See the module docstring; ``video``: more :class:`~topocap_model.videos.VideoSettings` fields of every
    render (``capsule_radius``, ``supersample``, ``fill``)."""
    from mobjaverse.synthetic.topologies import write_more_of_topologies
    from topocap_model.videos import VideoSettings

    from .synthetic_data import cut_into_windows

    out.mkdir(parents=True, exist_ok=True)
    splits = available_splits(data)
    info: dict = {}
    # the flow model decodes its samples with no input motion: the frozen CVAE's root head must have learnt the travel
    ov = [f"train.max_minutes={cvae_minutes}", f"seed={seed}", "model.root_motion=decoded"]
    cvae, cmeta = cli_common.train_once(data, _config(cvae_config), "cvae", ov, out / "cvae")
    window = int(cmeta["train_config"]["window"])
    rows_c = [r for s in splits for r in evaluate(cvae, data, s, window=window, baselines=True)]
    info["cvae_steps"] = cmeta["step"]
    vdata = data  # the clips the videos show: the dataset's, or (window_clips) cut into windows
    if window_clips:
        vdata = out / f"window_clips_{window_clips}"
        if not (vdata / "clips").is_dir():
            log.info("%d clips of %d frames in %s", cut_into_windows(data, vdata, window_clips), window_clips, vdata)
    video = video or {}
    _render(vdata, VideoSettings(size=size, seed=seed, videos_per_clip=videos_per_clip, **video))
    train_data = vdata  # what the flow model trains on: the videos of vdata, and (more_clips) of more clips
    if more_clips:
        more = out / f"more_clips_{more_clips}"
        if not (more / "clips").is_dir():
            whole = more / "whole" if window_clips else more
            n = write_more_of_topologies(data, whole, more_clips, seed=seed + 1000)
            if window_clips:
                n = cut_into_windows(whole, more, window_clips)
            log.info("%d more training clips in %s", n, more)
        _render(more, VideoSettings(size=size, seed=seed + 1000, videos_per_clip=videos_per_clip, **video))
        train_data = _linked(out / "flow_data", [vdata, more])
    ov = [
        f"train.max_minutes={flow_minutes}",
        f"seed={seed}",
        f"model.cvae_checkpoint={out / 'cvae'}",
        f"train.window={window}",
        *overrides,
    ]
    flow, fmeta = cli_common.train_once(train_data, _config(flow_config), "flow", ov, out / "flow")
    info["flow_steps"] = fmeta["step"]
    # the samples at temperature 1 and the deterministic one from the noise's mean (temperature 0)
    temps = (1.0, 0.0)
    rows_f = [r for s in splits for r in evaluate_flow(flow, vdata, s, window=window, seed=seed, temperatures=temps)]
    text = (
        f"CVAE reconstruction ({info['cvae_steps']} steps), window {window}:\n\n{format_table(rows_c)}\n\n"
        f"Flow model from video ({info['flow_steps']} steps), window {window}:\n\n"
        f"{format_table(rows_f)}\n"
    )
    return cli_common.write_results(out, {"cvae": rows_c, "flow": rows_f, **info}, text)


def _render(data: Path, settings) -> None:
    """``topocap render-videos`` of ``data`` (finished tasks are kept; a table of other settings is refused)."""
    from topocap_model.videos import render_videos

    t0 = time.perf_counter()
    s = render_videos(data, settings, progress=True)
    log.info("rendered %d videos (%d failed) in %.1f min", s.written, len(s.failed), (time.perf_counter() - t0) / 60)


def _linked(dst: Path, sources: list[Path], tables: tuple[str, ...] = ("clips", "videos")) -> Path:
    """A dataset folder ``dst`` whose tables hold every shard of ``sources`` (hard links where the file system
    allows, else copies; each name prefixed by its source's position), built once."""
    if (dst / ".complete").is_file():
        return dst
    for table in tables:
        (dst / table).mkdir(parents=True, exist_ok=True)
        for k, src in enumerate(sources):
            for f in sorted((src / table).glob("*.parquet")):
                target = dst / table / f"{k}-{f.name}"
                target.unlink(missing_ok=True)
                try:
                    os.link(f, target)
                except OSError:
                    shutil.copy2(f, target)
    (dst / ".complete").write_text("")
    return dst


def main(argv: list[str] | None = None) -> int:
    p = cli_common.parser(__doc__, "runs/flow_results", "flow config overrides")
    p.add_argument("--size", type=int, default=64, help="rendered frame size")
    p.add_argument("--videos-per-clip", type=int, default=1, help="rendered videos per clip, each its own camera")
    p.add_argument(
        "--window-clips",
        type=int,
        metavar="FRAMES",
        help="train and evaluate the flow model on the clips cut into clips of FRAMES frames (each video "
        "then framed on its window; held-out clips keep their first window)",
    )
    p.add_argument(
        "--more-clips",
        type=int,
        default=0,
        metavar="N",
        help="the flow model also trains on videos of N more generated clips of every training tree "
        "(cut and rendered as the others; the CVAE and tables keep the dataset's clips)",
    )
    add_look_arguments(p)
    p.add_argument("--cvae-minutes", type=float, default=10.0)
    p.add_argument("--flow-minutes", type=float, default=10.0)
    p.add_argument("--cvae-config", default="small")
    p.add_argument("--flow-config", default="flow_small")
    a = p.parse_args(argv)
    cli_common.set_up(a)
    print(
        run(
            a.data,
            a.out,
            a.cvae_minutes,
            a.flow_minutes,
            a.cvae_config,
            a.flow_config,
            a.size,
            a.seed,
            a.overrides,
            a.videos_per_clip,
            a.window_clips,
            a.more_clips,
            look_fields(a),
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
