"""``topocap eval`` on hostile checkpoints: a tiny ``last.pt`` whose pickle allocates gigabytes, configs whose
layers or windows cost minutes and gigabytes while sizing, and configs of the wrong type. Each is refused
with one line naming the file, within a memory ceiling measured on the child process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from topocap_model import checkpoint as ckpt  # noqa: E402
from topocap_model import registry  # noqa: E402
from topocap_model.config import TrainConfig  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
#: what a refusal may add to the child's peak RSS over its start (torch and the command imported, the first one
#: loaded); the attacks asked for 2 GB and more. Relative, since the start itself varies with the environment.
RSS_MB = 800
SECONDS = 120


class Amplifier:
    """Pickles as ``bytearray(n)``: a few bytes on disk, ``n`` bytes when unpickled."""

    def __init__(self, n: int):
        self.n = n

    def __reduce__(self):
        return bytearray, (self.n,)


CHILD = r"""
import contextlib, io, json, resource, sys
import torch
from topocap_model.cli import main
data = sys.argv[1]
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
for path in sys.argv[2:]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            rc = main(["eval", "cvae", "--data", data, "--checkpoint", path])
        except BaseException as e:  # a traceback out of main is a failure the test reports
            rc, _ = 99, err.write(f"Traceback: {type(e).__name__}: {e}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - base
    print(json.dumps({"path": path, "rc": rc, "stderr": err.getvalue()[-3000:], "peak_mb": peak}), flush=True)
"""


def _eval_all(paths: list[Path], data: Path) -> dict[str, dict]:
    """``topocap eval cvae`` on each checkpoint in one child process (torch imported once): rc, stderr and
    the child's peak RSS after each, over its RSS once torch and the command are imported."""
    cmd = [sys.executable, "-c", CHILD, str(data), *map(str, paths)]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=SECONDS, env=env)
    got = {}
    for line in p.stdout.splitlines():
        if line.startswith("{"):
            r = json.loads(line)
            got[r["path"]] = r
    assert len(got) == len(paths), p.stderr[-3000:]
    return got


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory) -> Path:
    """A real exported smoke-size CVAE (``model.safetensors`` + ``config.json``)."""
    root = tmp_path_factory.mktemp("run")
    spec = registry.get("cvae")
    cfg = spec.config_cls(dim=16, heads=2, enc_layers=1, dec_layers=1, latent_dim=8, num_latents=2)
    ckpt.export(root, "cvae", cfg, TrainConfig(window=8), spec.build(cfg).state_dict(), step=0)
    return root


def _edited(run_folder: Path, dest: Path, edit) -> Path:
    dest.mkdir()
    (dest / ckpt.WEIGHTS).write_bytes((run_folder / ckpt.WEIGHTS).read_bytes())
    meta = json.loads((run_folder / ckpt.CONFIG).read_text())
    edit(meta)
    (dest / ckpt.CONFIG).write_text(json.dumps(meta))
    return dest


def _refused(r: dict, path: Path, *words: str) -> None:
    assert r["rc"] not in (0, 99), r
    assert "Traceback" not in r["stderr"], r["stderr"]
    assert str(path) in r["stderr"] and all(w in r["stderr"] for w in words), r["stderr"]
    assert r["peak_mb"] < RSS_MB, f"peak RSS {r['peak_mb']:.0f} MB over the start before refusing {path}"


CASES = {
    "layers": (lambda m: m["model_config"].update(enc_layers=3000, dec_layers=3000), ("enc_layers",)),
    "deep": (lambda m: m["model_config"].update(latent_layers=100_000), ("latent_layers",)),
    "window": (lambda m: m["train_config"].update(window=10**12), ("window",)),
    "window_float": (lambda m: m["train_config"].update(window=1e7), ("window",)),
    "list": (lambda m: m.update(model_config=[1, 2, 3]), ("model_config", "list")),
    "string_dim": (lambda m: m["model_config"].update(dim="16"), ("dim",)),
    "nan": (lambda m: m["model_config"].update(mlp_ratio=float("nan")), ("mlp_ratio",)),
    "train_list": (lambda m: m.update(train_config=["window"]), ("train_config",)),
    "name": (lambda m: m.update(model_name=["cvae"]), ("model_name",)),
}


def test_hostile_checkpoints_are_refused_naming_the_file(tmp_path, run_folder):
    amplifier = tmp_path / "last.pt"
    torch.save({"model_name": "cvae", "model_config": {}, "model": {}, "pad": Amplifier(2 << 30)}, amplifier)
    assert amplifier.stat().st_size < 4096
    folders = {k: _edited(run_folder, tmp_path / k, edit) for k, (edit, _) in CASES.items()}
    got = _eval_all([*folders.values(), amplifier], tmp_path)
    for k, folder in folders.items():
        _refused(got[str(folder)], folder, *CASES[k][1])
    _refused(got[str(amplifier)], amplifier, "bytearray")  # last: before the check it costs gigabytes


def test_a_compressed_member_is_refused(tmp_path):
    import zipfile

    good = tmp_path / "good.pt"
    torch.save({"model_name": "cvae", "model_config": {}, "model": {}}, good)
    bad = tmp_path / "zipped.pt"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bad, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info))
    with pytest.raises(ValueError, match="compressed"):
        ckpt.load(bad)
