import pytest
import torch

from mobjaverse.synthetic.topologies import write_dataset
from topocap_model import baselines
from topocap_model.cvae import GraphCVAE, cvae_smoke
from topocap_model.evaluate import batch_metrics as model_metrics

from .helpers import batch_from_clips, make_clips

torch.set_num_threads(1)


def _static(batch, frame=3):
    """The batch with every frame replaced by frame ``frame`` (a clip that does not move)."""
    b = dict(batch)
    b["rotations"] = batch["rotations"][:, frame : frame + 1].expand_as(batch["rotations"]).clone()
    b["offsets"] = batch["offsets"][:, frame : frame + 1].expand_as(batch["offsets"]).clone()
    return b


def test_first_frame_held_is_exact_on_a_still_clip_and_not_on_a_moving_one():
    batch = batch_from_clips(make_clips(3, frames=12))
    still = baselines.batch_metrics("first frame held", _static(batch))
    assert torch.allclose(still["mpjpe"], torch.zeros(3), atol=1e-3)
    assert torch.allclose(still["gd"], torch.zeros(3), atol=1e-3)
    moving = baselines.batch_metrics("first frame held", batch)
    assert bool((moving["mpjpe"] > 1.0).all()) and bool((moving["mpjve"] > 0).all())


def test_rest_pose_is_exact_on_a_clip_standing_in_rest_pose():
    batch = batch_from_clips(make_clips(2, frames=8))
    rest = dict(batch)
    rest["rotations"] = torch.zeros_like(batch["rotations"])
    rest["rotations"][..., 0] = 1
    rest["offsets"] = torch.zeros_like(batch["offsets"])
    rest["offsets"][:, :, 0] = torch.tensor([0.3, -0.1, 2.0])  # standing somewhere else in the scene
    vals = baselines.batch_metrics("rest pose", rest)
    assert torch.allclose(vals["mpjpe"], torch.zeros(2), atol=1e-3)
    assert bool((baselines.batch_metrics("rest pose", batch)["mpjpe"] > 1.0).all())


def _assert_untrained_model_is(baseline: str, batch, **config):
    """An untrained CVAE of ``config`` scores exactly as ``baseline`` on ``batch``."""
    model = GraphCVAE(cvae_smoke(**config)).eval()
    with torch.no_grad():
        got = model_metrics(model, batch)
    want = baselines.batch_metrics(baseline, batch)
    for k in ("mpjpe", "mpjve", "cd", "gd"):
        assert torch.allclose(got[k], want[k], rtol=1e-3, atol=1e-3), k


def test_rest_pose_is_what_an_untrained_cvae_outputs():
    batch = batch_from_clips(make_clips(3, frames=10))
    # zero-initialised head, the root as decoded: the rest pose where the window's root starts
    _assert_untrained_model_is("rest pose", batch, root_motion="decoded")


def test_evaluate_over_a_split_and_unknown_name(tmp_path):
    data = write_dataset(
        tmp_path / "d", clips_per_topology=2, frames=12, seen=((2, 3, 2, 0, 1),), unseen=((4, 3, 1, 1, 1),)
    )
    r = baselines.evaluate("first frame held", data, "val_unseen", window=8)
    assert r["clips"] == 2 and r["model"] == "first frame held" and r["split"] == "val_unseen"
    assert r["mpjpe"] > 0 and r["cd"] > 0
    with pytest.raises(ValueError, match="unknown baseline"):
        baselines.evaluate("mean pose", data, "val_seen")


def test_ablation_table_has_baseline_rows(tmp_path):
    from pathlib import Path

    from experiments.ablation import run

    data = write_dataset(
        tmp_path / "d", clips_per_topology=2, frames=12, seen=((2, 3, 2, 0, 1),), unseen=((4, 3, 1, 1, 1),)
    )
    config = Path(baselines.__file__).parent / "configs" / "smoke.yaml"
    table = run(data, tmp_path / "out", 1.0, 1, config, variants=["full"])
    rows = [line.split("|")[1].strip() for line in table.splitlines()[2:]]
    assert rows == ["full", *baselines.BASELINES]


def test_first_frame_on_the_input_root_is_what_an_untrained_first_frame_cvae_outputs():
    """The root's motion passes through, every other joint holds its first frame: exactly an untrained CVAE that
    decodes from the first frame with the root from the input; on a clip whose body is still and whose root
    moves it is exact where holding the whole first frame is not."""
    batch = batch_from_clips(make_clips(3, frames=10))
    _assert_untrained_model_is("first frame, input root", batch, reference="first_frame")
    carried = _static(batch, frame=0)
    carried["rotations"][:, :, 0] = batch["rotations"][:, :, 0]
    carried["offsets"][:, :, 0] = batch["offsets"][:, :, 0]
    exact = baselines.batch_metrics("first frame, input root", carried)
    assert torch.allclose(exact["mpjpe"], torch.zeros(3), atol=1e-3)
    assert bool((baselines.batch_metrics("first frame held", carried)["mpjpe"] > 1.0).all())
