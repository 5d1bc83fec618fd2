"""``topocap render-videos`` and ``topocap features`` on the task framework, through the command line: a rerun is a
no-op, other options or a changed input are refused (or replaced with ``--overwrite`` once the new table is
complete), and a killed run resumes to the bytes of an uninterrupted one."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mobjaverse.shards import ShardReader
from mobjaverse.synthetic.topologies import write_unsplit
from mobjaverse.verify import verify_dataset
from topocap_model.flow.data import VideoWindowDataset

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}


def _renderer_or_skip():
    try:
        from mobjaverse.render import get_backend

        get_backend("pyrender").close()
    except Exception as e:  # noqa: BLE001 - no OpenGL / OSMesa on this machine
        pytest.skip(f"pyrender backend unavailable: {e}")


def topocap(*args, check: int | None = 0) -> subprocess.CompletedProcess:
    r = subprocess.run(
        [sys.executable, "-m", "topocap_model.cli", *map(str, args), "--quiet"],
        cwd=REPO,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=600,
    )
    if check is not None:
        assert r.returncode == check, r.stderr[-3000:]
    return r


def files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (bookkeeping included), by relative path, with its bytes."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def shards(data: Path, table: str) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((data / table).glob("*.parquet"))}


def render(data, *extra, check=0):
    return topocap("render-videos", "--data", data, "--size", "16", "--clips-per-shard", "1", *extra, check=check)


def test_render_videos_rerun_is_a_no_op_and_other_options_are_refused_or_replaced(tmp_path):
    _renderer_or_skip()
    data = write_unsplit(tmp_path / "d", n=3, frames=4)
    assert "videos written 3, tasks already done 0" in render(data).stdout
    assert (data / "videos" / "_config.json").is_file()  # the plan, in the task framework's one dialect
    assert sorted((data / "videos" / "_done").iterdir()) == sorted(
        data / "videos" / "_done" / f"task-0000{k}.json" for k in range(3)
    )
    before = files(data / "videos")
    stamps = {p: p.stat().st_mtime_ns for p in (data / "videos").rglob("*")}
    assert "videos written 0, tasks already done 3" in render(data).stdout
    assert files(data / "videos") == before  # the same bytes, nothing rewritten
    assert {p: p.stat().st_mtime_ns for p in (data / "videos").rglob("*")} == stamps
    for extra, differs in (
        (["--videos-per-clip", "2"], "settings.videos_per_clip 1 -> 2"),
        (["--fill", "0.8", "1.0"], "settings.fill null -> [0.8, 1.0]"),
        (["--seed", "1"], "settings.seed 0 -> 1"),
        (["--clips-per-shard", "2"], "clips_per_shard 1 -> 2"),
    ):
        args = ["render-videos", "--data", data, "--size", "16", "--clips-per-shard", "1", *extra]
        r = topocap(*args, check=2)  # (a later option wins: --clips-per-shard 2)
        assert str(data / "videos") in r.stderr and differs in r.stderr and "--overwrite" in r.stderr, r.stderr
        assert files(data / "videos") == before  # refused before anything was written
    # --overwrite replaces the table with the one these options give, whole
    r = render(data, "--videos-per-clip", "2", "--overwrite")
    assert "videos written 6" in r.stdout
    fresh = write_unsplit(tmp_path / "fresh", n=3, frames=4)
    render(fresh, "--videos-per-clip", "2")
    assert shards(data, "videos") == shards(fresh, "videos")
    assert len(ShardReader(data, "videos", cache_dir=None)) == 6
    assert not [p for p in data.iterdir() if p.name.startswith(".videos")]  # nothing of the swap is left
    assert "videos written 0, tasks already done 3" in render(data, "--videos-per-clip", "2").stdout
    assert verify_dataset(data).ok


def test_a_recurated_input_is_never_served_stale_videos_or_features(tmp_path):
    """Clips rewritten under the same shard name (as a curation rerun does) change the plan of ``videos``; new videos
    change the plan of ``features``; another encoder's weights change it too."""
    _renderer_or_skip()
    transformers = pytest.importorskip("transformers")
    import torch

    def dino(path, seed):
        cfg = transformers.Dinov2Config(
            hidden_size=16,
            num_hidden_layers=1,
            num_attention_heads=2,
            intermediate_size=32,
            patch_size=8,
            image_size=32,
        )
        torch.manual_seed(seed)
        transformers.Dinov2Model(cfg).save_pretrained(path)

    dino(tmp_path / "dino", 0)
    data = write_unsplit(tmp_path / "d", n=2, frames=3)
    render(data)
    feat = ["features", "--data", data, "--encoder-path", tmp_path / "dino", "--grid", "2", "--image-size", "16"]
    assert "features of 2 videos" in topocap(*feat).stdout
    features = files(data / "features")
    r = topocap(*feat[:-1], "24", check=2)
    assert "image_size 16 -> 24" in r.stderr and str(data / "features") in r.stderr
    dino(tmp_path / "dino", 1)  # other weights in the same folder
    r = topocap(*feat, check=2)
    assert "encoder.weights changed" in r.stderr
    dino(tmp_path / "dino", 0)
    assert "features of 0 videos" in topocap(*feat).stdout and files(data / "features") == features

    old_videos = shards(data, "videos")
    shutil.rmtree(data / "clips")
    write_unsplit(data, n=2, frames=3, seed=1)  # re-curated: the same shard name and clip ids, other motion
    r = render(data, check=2)
    assert "input.clips changed" in r.stderr and str(data / "videos") in r.stderr
    assert shards(data, "videos") == old_videos  # refused, nothing touched
    render(data, "--overwrite")
    assert shards(data, "videos") != old_videos
    fresh = write_unsplit(tmp_path / "fresh", n=2, frames=3, seed=1)
    render(fresh)
    assert shards(data, "videos") == shards(fresh, "videos")
    r = topocap(*feat, check=2)  # the features were made from the old videos
    assert "input.videos changed" in r.stderr and str(data / "features") in r.stderr
    with pytest.raises(ValueError, match="features was made from another videos table"):
        VideoWindowDataset(data, use_features=True, window=2)  # nor does training read them
    assert "features of 2 videos" in topocap(*feat, "--overwrite").stdout
    assert len(VideoWindowDataset(data, use_features=True, window=2)) == 2
    topocap(*[fresh if a == data else a for a in feat])
    assert shards(data, "features") == shards(fresh, "features")


def _kill_after_markers(args: list, tasks: Path) -> int:
    """Start ``topocap ARGS``, SIGKILL it once a first task's marker is in ``tasks``; returns the markers there."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "topocap_model.cli", *map(str, args), "--quiet"],
        cwd=REPO,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    t0 = time.monotonic()
    while proc.poll() is None and not list(tasks.glob("task-*.json")) and time.monotonic() - t0 < 300:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return len(list(tasks.glob("task-*.json")))


def test_a_killed_render_resumes_to_the_bytes_of_an_uninterrupted_one(tmp_path):
    """SIGKILL once some tasks are done, first of a new table, then of an ``--overwrite``: the rerun redoes only the
    unfinished tasks and gives the same shards as one run; until an overwrite completes the old table stays whole."""
    _renderer_or_skip()
    n = 6
    args = ["--size", "48", "--clips-per-shard", "1"]
    data, fresh = write_unsplit(tmp_path / "d", n=n, frames=24), write_unsplit(tmp_path / "fresh", n=n, frames=24)
    done = _kill_after_markers(["render-videos", "--data", data, *args], data / "videos" / "_done")
    assert 1 <= done < n, done
    with pytest.raises(ValueError, match=f"{done} of its {n} tasks are done; run `topocap render-videos` again"):
        VideoWindowDataset(data, image_size=16, window=4)  # the part of the table a killed run left is not served
    r = topocap("render-videos", "--data", data, *args)
    assert f"videos written {n - done}, tasks already done {done}" in r.stdout
    topocap("render-videos", "--data", fresh, *args)
    assert shards(data, "videos") == shards(fresh, "videos")
    assert not [p for p in (data / "videos").rglob(".*")]  # no temporary file of the killed attempt

    old = shards(data, "videos")
    again = [*args, "--seed", "1"]
    staged = data / ".videos.new" / "videos" / "_done"  # where the replacement is built
    done = _kill_after_markers(["render-videos", "--data", data, *again, "--overwrite"], staged)
    assert 1 <= done < n, done
    assert shards(data, "videos") == old  # the old table, whole, until the new one is complete
    assert verify_dataset(data).ok
    assert "settings.seed 0 -> 1" in topocap("render-videos", "--data", data, *again, check=2).stderr
    r = topocap("render-videos", "--data", data, *again, "--overwrite")
    assert f"tasks already done {done}" in r.stdout
    topocap("render-videos", "--data", fresh, *again, "--overwrite")
    assert shards(data, "videos") == shards(fresh, "videos") != old
    assert verify_dataset(data).ok


def test_a_killed_feature_cache_resumes_to_the_bytes_of_an_uninterrupted_one(tmp_path):
    transformers = pytest.importorskip("transformers")
    import torch

    from experiments.placeholder_videos import write_placeholder_videos

    cfg = transformers.Dinov2Config(
        hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32, patch_size=8, image_size=32
    )
    torch.manual_seed(0)
    transformers.Dinov2Model(cfg).save_pretrained(tmp_path / "dino")
    n = 12
    data, fresh = (write_placeholder_videos(write_unsplit(tmp_path / k, n=n, frames=48)) for k in ("d", "fresh"))
    args = ["--encoder-path", tmp_path / "dino", "--grid", "2", "--image-size", "64", "--videos-per-shard", "1"]
    done = _kill_after_markers(["features", "--data", data, *args], data / "features" / "_done")
    assert 1 <= done < n, done
    assert f"features of {n - done} videos" in topocap("features", "--data", data, *args).stdout
    topocap("features", "--data", fresh, *args)
    assert shards(data, "features") == shards(fresh, "features")
    assert not [p for p in (data / "features").rglob(".*")]
