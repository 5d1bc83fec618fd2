"""Every config, packaged (topocap_model/configs/*.yaml) or an experiment's (experiments/configs/*.yaml), loads and
trains a few steps at a tiny size."""

from pathlib import Path

import pytest
import yaml

from experiments.placeholder_videos import write_placeholder_videos
from mobjaverse.synthetic.topologies import write_dataset
from topocap_model.checkpoint import load_model
from topocap_model.train import load_config, train

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted(
    [*(ROOT / "topocap_model" / "configs").glob("*.yaml"), *(ROOT / "experiments" / "configs").glob("*.yaml")]
)
#: Small enough for a few seconds per config, whatever size the file asks for.
TINY = ["train.steps=2", "train.batch_size=2", "train.window=8", "train.max_minutes=5", "train.log_every=1"]


def _kind(path: Path) -> str:
    return "flow" if path.stem.startswith("flow") else "cvae"


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = write_dataset(tmp_path_factory.mktemp("cfg") / "data", clips_per_topology=2, frames=12)
    return write_placeholder_videos(root, size=16)


@pytest.fixture(scope="module")
def cvae_run(data, tmp_path_factory):
    mcfg, tcfg = load_config(ROOT / "topocap_model" / "configs" / "smoke.yaml", overrides=TINY)
    out = tmp_path_factory.mktemp("cvae")
    train(data, mcfg, tcfg, out, progress=False)
    return out


def test_every_config_is_tested():
    expected = {"cpu_recipe", "cpu_recipe_wide_latent", "smoke", "small", "flow_smoke", "flow_small"}
    assert expected <= {p.stem for p in CONFIGS}
    packaged = {p.stem for p in (ROOT / "topocap_model" / "configs").glob("*.yaml")}
    assert packaged == {"smoke", "small", "flow_smoke", "flow_small"}  # the experiments' own stay out of the wheel


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_config_loads_and_trains(path, data, cvae_run, tmp_path):
    kind = _kind(path)
    declared = yaml.safe_load(path.read_text())
    extra = [f"model.cvae_checkpoint={cvae_run}"] if kind == "flow" else []
    shrink = ["model.preset=smoke"] if declared["model"].get("preset") not in (None, "smoke") else []
    mcfg, tcfg = load_config(path, kind, TINY + shrink + extra)
    for key, value in declared["model"].items():  # the file's own settings survive (bar the size preset)
        if key != "preset":
            assert getattr(mcfg, key) == value, key
    for key, value in declared.get("train", {}).items():
        if f"train.{key}" not in " ".join(TINY):
            assert getattr(tcfg, key) == value, key
    final = train(data, mcfg, tcfg, tmp_path / "run", progress=False, model_name=kind)
    model, state = load_model(final)
    assert state["step"] == 2 and state["model_name"] == kind
    assert (tmp_path / "run" / "model.safetensors").is_file()
