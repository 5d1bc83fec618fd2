import json

import pytest
import torch
from safetensors.torch import load_file

from mobjaverse.synthetic.topologies import write_unsplit
from topocap_model import checkpoint as ckpt
from topocap_model import registry
from topocap_model.cli import main
from topocap_model.config import parse_overrides
from topocap_model.cvae import CVAEConfig
from topocap_model.train import load_config

torch.set_num_threads(1)


def test_registry_names_and_lookup():
    assert {"cvae", "flow"} <= set(registry.NAMES)
    spec = registry.get("cvae")
    assert spec.config_cls is CVAEConfig and "smoke" in spec.presets
    assert registry.name_of(CVAEConfig()) == "cvae"
    with pytest.raises(ValueError, match="unknown model 'gan'"):
        registry.get("gan")


def test_overrides_apply_after_the_file(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("model:\n  preset: smoke\n  dim: 32\ntrain:\n  steps: 7\n")
    mcfg, tcfg = load_config(p, "cvae", ["model.dim=48", "train.lr=1e-3", "ema=0", "w_kl=0.5", "heads=4"])
    assert (mcfg.dim, mcfg.heads, mcfg.w_kl) == (48, 4, 0.5)
    assert (tcfg.steps, tcfg.lr, tcfg.ema) == (7, 1e-3, 0)
    mcfg, _ = load_config(None, "cvae", ["preset=small"])
    assert mcfg.dim == 64
    with pytest.raises(ValueError, match="neither a model nor a train key"):
        load_config(p, "cvae", ["dimm=3"])
    with pytest.raises(ValueError, match="key=value"):
        parse_overrides(["steps"])
    with pytest.raises(ValueError, match="section must be"):
        parse_overrides(["optim.lr=3"])
    with pytest.raises(ValueError, match="unknown keys"):
        load_config(p, "cvae", ["train.stepz=3"])


def test_run_folder_holds_safetensors_and_config(tmp_path, capsys):
    data = write_unsplit(tmp_path / "d", n=3, frames=10)
    run = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "cvae",
                "--data",
                str(data),
                "--config",
                "smoke",
                "--out",
                str(run),
                "--quiet",
                "train.steps=3",
                "train.batch_size=2",
                "window=8",
                "ckpt_every=100",
            ]
        )
        == 0
    )
    meta = json.loads((run / "config.json").read_text())
    assert meta["model_name"] == "cvae" and meta["step"] == 3 and meta["weights"] == "ema"
    assert meta["model_config"]["dim"] == 32 and meta["train_config"]["window"] == 8
    weights = load_file(str(run / "model.safetensors"))
    state = torch.load(run / "last.pt", weights_only=True)
    assert state["model_name"] == "cvae"
    assert set(weights) == set(state["ema"]) and all(torch.equal(weights[k], state["ema"][k]) for k in weights)
    for path in (run, run / "model.safetensors", run / "final.pt"):
        model, m = ckpt.load_model(path)
        assert m["model_name"] == "cvae" and model.cfg.dim == 32
        assert all(torch.equal(v, weights[k]) for k, v in model.state_dict().items())
    capsys.readouterr()
    assert main(["eval", "cvae", "--data", str(data), "--checkpoint", str(run)]) == 0
    assert "MPJPE (mm)" in capsys.readouterr().out
    assert main(["eval", "flow", "--data", str(data), "--checkpoint", str(run)]) == 2
    assert "holds a cvae model" in capsys.readouterr().err
    (run / "config.json").unlink()
    with pytest.raises(FileNotFoundError, match="config.json"):
        ckpt.load_model(run)


def test_checkpoint_asking_for_absurd_sizes_is_refused_before_allocating(tmp_path):
    import resource

    spec = registry.get("cvae")
    cfg = spec.config_cls()
    model = spec.build(cfg)
    ckpt.export(tmp_path, "cvae", cfg, {}, model.state_dict(), step=0)
    meta = json.loads((tmp_path / "config.json").read_text())
    meta["model_config"]["dim"] = 65536
    (tmp_path / "config.json").write_text(json.dumps(meta))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(ValueError, match="GiB"):
        ckpt.load_model(tmp_path)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 512 * 1024  # KiB: nothing like 16 GiB
    meta["model_config"]["dim"] = -3
    (tmp_path / "config.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError):
        ckpt.load_model(tmp_path)
