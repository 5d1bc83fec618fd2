"""The paper's Table 4 at small scale: the flow model per split and keyframe stride, against the baselines.

    python -m topocap_model.experiments.flow_results --data DIR [--generate] [--cvae-minutes 10] [--flow-minutes 10]
                                                     [--videos-per-clip 1] [--window-clips FRAMES]

Steps, each skipped when its output exists (so a rerun resumes): generated clips (``--generate``), the
CVAE (``--cvae-config``, default ``small``) and its reconstruction table with the baselines, the training
videos (``topocap render-videos``: ``--videos-per-clip`` random cameras per clip, default 1; with
``--window-clips FRAMES`` of the clips cut into windows first, :func:`.synthetic_data.cut_into_windows`, so
that every video is framed on its window), the flow model on the videos (``--flow-config``, default
``flow_small``, with the CVAE frozen), and its table on ``val_seen`` and ``val_unseen`` at strides 1, 4 and
8, sampled at temperature 1 and 0 (the deterministic sample; ``flow T=0`` rows), with the regression head's
rows when it has one (``model.w_aux``). ``OUT/results.md`` holds both tables and ``OUT/results.json`` the
rows. The same command runs on a GPU machine unchanged (the training loop picks CUDA when there is one).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from ..evaluate import available_splits, evaluate, evaluate_flow, format_table
from . import cli_common

log = logging.getLogger(__name__)
CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _config(name: str) -> Path:
    p = Path(name)
    return p if p.is_file() else CONFIGS / f"{name}.yaml"


def run(data: Path, out: Path, cvae_minutes: float, flow_minutes: float, cvae_config: str, flow_config: str,
        size: int, seed: int, overrides: list[str], videos_per_clip: int = 1,
        window_clips: int | None = None) -> str:  # fmt: skip
    from ..videos import VideoSettings, render_videos
    from .synthetic_data import cut_into_windows

    out.mkdir(parents=True, exist_ok=True)
    splits = available_splits(data)
    info: dict = {}
    ov = [f"train.max_minutes={cvae_minutes}", f"seed={seed}"]
    cvae, cmeta = cli_common.train_once(data, _config(cvae_config), "cvae", ov, out / "cvae")
    window = int(cmeta["train_config"]["window"])
    rows_c = [r for s in splits for r in evaluate(cvae, data, s, window=window, baselines=True)]
    info["cvae_steps"] = cmeta["step"]
    vdata = data  # the clips the videos show: the dataset's, or (window_clips) cut into windows
    if window_clips:
        vdata = out / f"window_clips_{window_clips}"
        if not (vdata / "clips").is_dir():
            log.info("%d clips of %d frames in %s", cut_into_windows(data, vdata, window_clips), window_clips, vdata)
    if not (vdata / "videos").is_dir():
        t0 = time.perf_counter()
        s = render_videos(vdata, VideoSettings(size=size, seed=seed, videos_per_clip=videos_per_clip), progress=True)
        minutes = (time.perf_counter() - t0) / 60
        log.info("rendered %d videos (%d failed) in %.1f min", s.written, len(s.failed), minutes)
    ov = [f"train.max_minutes={flow_minutes}", f"seed={seed}", f"model.cvae_checkpoint={out / 'cvae'}",
          f"train.window={window}", *overrides]  # fmt: skip
    flow, fmeta = cli_common.train_once(vdata, _config(flow_config), "flow", ov, out / "flow")
    info["flow_steps"] = fmeta["step"]
    # the samples at temperature 1 and the deterministic one from the noise's mean (temperature 0)
    temps = (1.0, 0.0)
    rows_f = [r for s in splits for r in evaluate_flow(flow, vdata, s, window=window, seed=seed, temperatures=temps)]
    text = (f"CVAE reconstruction ({info['cvae_steps']} steps), window {window}:\n\n{format_table(rows_c)}\n\n"
            f"Flow model from video ({info['flow_steps']} steps), window {window}:\n\n"
            f"{format_table(rows_f)}\n")  # fmt: skip
    return cli_common.write_results(out, {"cvae": rows_c, "flow": rows_f, **info}, text)


def main(argv: list[str] | None = None) -> int:
    p = cli_common.parser(__doc__, "runs/flow_results", "flow config overrides")
    p.add_argument("--size", type=int, default=64, help="rendered frame size")
    p.add_argument("--videos-per-clip", type=int, default=1, help="rendered videos per clip, each its own camera")
    p.add_argument("--window-clips", type=int, metavar="FRAMES",
                   help="train and evaluate the flow model on the clips cut into clips of FRAMES frames (each video "
                        "then framed on its window; held-out clips keep their first window)")  # fmt: skip
    p.add_argument("--cvae-minutes", type=float, default=10.0)
    p.add_argument("--flow-minutes", type=float, default=10.0)
    p.add_argument("--cvae-config", default="small")
    p.add_argument("--flow-config", default="flow_small")
    a = p.parse_args(argv)
    cli_common.set_up(a)
    print(run(a.data, a.out, a.cvae_minutes, a.flow_minutes, a.cvae_config, a.flow_config, a.size, a.seed,
              a.overrides, a.videos_per_clip, a.window_clips))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
