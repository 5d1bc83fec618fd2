"""A third model registers from outside the package and goes through ``topocap train`` and ``topocap eval``
like the built-in two: its spec, its config, its evaluation and its own ``eval`` option, with no file of the
CVAE or the flow model touched."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pytest
import torch
from torch import nn

from mobjaverse.synthetic.topologies import write_dataset
from topocap_model import registry
from topocap_model.checkpoint import load_model
from topocap_model.cli import main
from topocap_model.spec import EvalOptions, ModelSpec

torch.set_num_threads(1)


@dataclass
class MeanConfig:
    """A model with one parameter: the mean of the first rotation component, learnt by MSE."""

    init: float = 0.0
    lr_scale: float = 1.0  # a model-specific training option, set as model.lr_scale


class MeanModel(nn.Module):
    def __init__(self, cfg: MeanConfig):
        super().__init__()
        self.cfg = cfg
        self.w = nn.Parameter(torch.full((1,), float(cfg.init)))


def _step(net, batch, cfg: MeanConfig):
    target = batch["rotations"][..., 0][batch["frame_mask"]].mean()
    loss = cfg.lr_scale * (net.w[0] - target) ** 2
    return loss, {"mse": float(loss.detach())}


def _loader(data, tcfg, cfg, split, seed):
    from mobjaverse.torch_data import make_loader

    return make_loader(data, tcfg.batch_size, window=tcfg.window, split=split, seed=seed, min_frames=2)


def _evaluate(model, data, split, options: EvalOptions):
    from topocap_model import baselines

    row = baselines.evaluate("rest pose", data, split, window=options.window, batch_size=options.batch_size)
    rows = [{**row, "model": options.extra["label"], "w": float(model.w.detach()[0])}]
    if options.baselines:
        rows.append(baselines.evaluate("first frame held", data, split, options.window, options.batch_size))
    return rows


def _eval_arguments(p):
    p.add_argument("--label", default="mean", help="the name of this model's rows")


SPEC = ModelSpec(
    "mean",
    MeanConfig,
    {"smoke": MeanConfig},
    MeanModel,
    _step,
    _loader,
    evaluate=_evaluate,
    add_eval_arguments=_eval_arguments,
)


@pytest.fixture
def mean_model():
    registry.register(SPEC)
    yield SPEC
    registry.unregister(SPEC.name)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("third") / "data", clips_per_topology=2, frames=12)


def test_a_registered_model_trains_and_evaluates_through_the_command_line(mean_model, data, tmp_path, capsys):
    run = tmp_path / "run"
    argv = ["train", "mean", "--data", str(data), "--out", str(run), "--steps", "3", "--quiet"]
    assert main([*argv, "model.init=0.5", "train.batch_size=2", "train.window=8", "train.warmup=1"]) == 0
    model, meta = load_model(run)
    assert meta["model_name"] == "mean" and meta["model_config"]["init"] == 0.5 and meta["step"] == 3
    assert isinstance(model, MeanModel) and float(model.w.detach()[0]) != 0.5  # trained
    capsys.readouterr()
    assert main(["eval", "mean", "--data", str(data), "--checkpoint", str(run), "--label", "m1", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["model"] for r in rows] == ["m1", "first frame held"] * 2
    assert {r["split"] for r in rows} == {"val_seen", "val_unseen"}
    assert rows[0]["w"] == pytest.approx(float(model.w.detach()[0]))


def test_a_models_own_options_belong_to_it_alone(mean_model, data, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["eval", "cvae", "--data", str(data), "--checkpoint", str(tmp_path), "--label", "x"])
    assert e.value.code == 2 and "--label" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "mean", "--help"])
    assert "--data" in capsys.readouterr().out


def test_unregistered_names_are_refused(capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "mean", "--data", "x"])
    assert e.value.code == 2 and "mean" in capsys.readouterr().err
    with pytest.raises(ValueError, match="already registered"):
        registry.register(ModelSpec("cvae", MeanConfig, {"smoke": MeanConfig}, MeanModel, _step, _loader))
