"""The fast training step keeps the maths: same losses and gradients as the original masks, and the options
of the CPU recipe (root-trajectory head, world-frame inputs, CPU-time budget) behave as documented."""

import pytest
import torch

from topocap_model import kinematics as K
from topocap_model import rotations as R
from topocap_model.attention import PreparedMask
from topocap_model.cvae import GraphCVAE, cvae_smoke
from topocap_model.cvae import model as C

from .helpers import loss_and_grads, perturbed_model

torch.set_num_threads(1)


_loss_and_grads = loss_and_grads


def _boolean_block_masks(neighbour_mask, frame_mask, t, j):
    """The original masks: plain booleans, each attention call expanding them and finding empty rows itself."""
    b = neighbour_mask.shape[0]
    graph = neighbour_mask[:, None].expand(b, t, j, j).reshape(b * t, j, j)
    return graph, frame_mask[:, None, None].expand(b, j, 1, t).reshape(b * j, 1, t)


@pytest.mark.parametrize(
    "kw", [dict(), dict(global_first=False), dict(root_head=True, world_inputs=True)], ids=["full", "local", "recipe"]
)
def test_prepared_masks_give_the_original_loss_and_gradients(batch, kw, monkeypatch):
    cfg = cvae_smoke(**kw)
    model = perturbed_model(cfg)
    masks = C.block_masks(batch["neighbour_mask"], batch["frame_mask"], 10, 9)
    assert all(isinstance(m, PreparedMask) for m in masks)
    loss, parts, grads = _loss_and_grads(model, batch, cfg)
    monkeypatch.setattr(C, "block_masks", _boolean_block_masks)
    monkeypatch.setattr(C, "prepare_mask", lambda mask, n, dtype=torch.float32: mask)
    ref_loss, ref_parts, ref_grads = _loss_and_grads(model, batch, cfg)
    torch.testing.assert_close(loss, ref_loss, rtol=1e-5, atol=1e-6)
    assert parts.keys() == ref_parts.keys()
    for g, r in zip(grads, ref_grads, strict=True):
        assert (g is None) == (r is None)
        if g is not None:
            torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("global_first", [True, False])
def test_root_head_moves_the_whole_skeleton_consistently(batch, global_first):
    torch.manual_seed(0)
    cfg = cvae_smoke(root_head=True, root_scale=2.0, global_first=global_first, root_motion="decoded")
    model = GraphCVAE(cfg).eval()
    with torch.no_grad():
        rest = model(batch, sample=False)  # zero-initialised heads: the rest pose
        assert torch.allclose(rest["local_off"], torch.zeros_like(rest["local_off"]), atol=1e-6)
        model.root_out.bias.copy_(torch.tensor([0.3, -0.1, 0.2]))
        out = model(batch, sample=False)
        jm = batch["joint_mask"][:, None, :, None]
        shift = torch.where(jm, out["global_pos"] - rest["global_pos"], 0)  # every real joint moves by 2 * bias
        expect = torch.where(jm, torch.tensor([0.6, -0.2, 0.4]).expand_as(shift), 0)
        torch.testing.assert_close(shift, expect, atol=1e-5, rtol=1e-5)
        # the locals (IK or the root offset rotated into the rest frame) reproduce the globals by FK
        rest_pos = torch.where(
            batch["joint_mask"][..., None],
            (batch["rest_positions"] - out["centre"][:, None]) / out["scale"][:, None, None],
            0,
        )
        _, g_pos = K.forward_doubling(
            batch["parents"], batch["rest_rotations"], rest_pos, out["local_rot"], out["local_off"]
        )
        torch.testing.assert_close(
            torch.where(jm, g_pos, 0), torch.where(jm, out["global_pos"], 0), atol=1e-4, rtol=1e-4
        )


def test_world_inputs_remove_the_rest_orientation(batch):
    """With world-frame inputs the encoder sees m r m⁻¹ and m o: a clip whose rest orientations are turned
    (and its locals conjugated to keep the same world motion) gives the encoder the same rotation inputs."""
    torch.manual_seed(0)
    model = GraphCVAE(cvae_smoke(world_inputs=True)).eval()
    seen = []
    model.joint_in.register_forward_hook(lambda m, a, out: seen.append(a[0].clone()))
    turn = R.normalize(torch.randn(batch["rest_rotations"].shape))
    other = dict(batch)
    other["rest_rotations"] = R.mul(batch["rest_rotations"], turn)  # m' = m u
    u = turn[:, None]
    other["rotations"] = R.mul(R.mul(R.conj(u), batch["rotations"]), u)  # r' = u⁻¹ r u: m' r' m'⁻¹ = m r m⁻¹
    other["offsets"] = R.rotate(R.conj(u), batch["offsets"])  # o' = u⁻¹ o: m' o' = m o
    with torch.no_grad():
        model.encode(batch)
        model.encode(other)
    m = (batch["frame_mask"][:, :, None] & batch["joint_mask"][:, None])[..., None]
    torch.testing.assert_close(
        torch.where(m, seen[1][..., :9], 0), torch.where(m, seen[0][..., :9], 0), atol=1e-5, rtol=1e-5
    )


def test_clock_must_be_wall_or_cpu(tmp_path):
    from mobjaverse.synthetic.topologies import write_dataset
    from topocap_model.config import TrainConfig
    from topocap_model.train import train

    data = write_dataset(tmp_path / "data", clips_per_topology=2, frames=16)
    with pytest.raises(ValueError, match="clock"):
        train(
            data,
            cvae_smoke(),
            TrainConfig(steps=1, batch_size=2, window=8, clock="gpu"),
            tmp_path / "run",
            progress=False,
        )


def test_recipe_initialisation_gives_an_informative_z(batch):
    """Default init: the z mean barely depends on the input and the noise (std 1) drowns it; the recipe's
    init (mu_init_std, logvar_init) starts with a mean that varies between clips and little noise."""
    torch.manual_seed(0)
    default = GraphCVAE(cvae_smoke()).eval()
    torch.manual_seed(0)
    recipe = GraphCVAE(cvae_smoke(mu_init_std=0.1, logvar_init=-6.0)).eval()
    with torch.no_grad():
        mu_d, lv_d = default.encode(batch)
        mu_r, lv_r = recipe.encode(batch)
    spread = lambda mu: mu[:, 0].std(0).mean()  # noqa: E731  # across clips, first frame
    assert spread(mu_r) > 20 * spread(mu_d)
    assert spread(mu_r) > 3 * lv_r.mul(0.5).exp().mean()  # signal above the noise
    assert spread(mu_d) < lv_d.mul(0.5).exp().mean() / 100  # the default: the noise dominates
    torch.testing.assert_close(lv_r.mean(), torch.tensor(-6.0), atol=0.1, rtol=0)


def test_cpu_recipe_config_loads_and_trains(tmp_path):
    from pathlib import Path

    from mobjaverse.synthetic.topologies import write_dataset
    from topocap_model.checkpoint import load_model
    from topocap_model.train import load_config, train

    path = Path(__file__).resolve().parents[2] / "experiments" / "configs" / "cpu_recipe.yaml"
    mcfg, tcfg = load_config(path, overrides=["train.steps=3", "batch_size=2", "window=8", "max_minutes=5"])
    assert mcfg.root_head and mcfg.world_inputs and mcfg.logvar_init == -6.0 and tcfg.clock == "cpu"
    data = write_dataset(tmp_path / "data", clips_per_topology=2, frames=16)
    final = train(data, mcfg, tcfg, tmp_path / "run", progress=False)
    model, state = load_model(final)
    assert state["step"] == 3 and model.cfg.root_head and model.root_out is not None
    assert 0 < state["elapsed_s"] < 60  # CPU seconds of the three steps


@pytest.mark.parametrize("config", ["cpu_recipe", "cpu_recipe_wide_latent"])
def test_cpu_recipe_script_trains_evaluates_and_resumes(tmp_path, config):
    import json

    from experiments import cpu_recipe
    from topocap_model.checkpoint import load_model

    data, out = tmp_path / "data", tmp_path / "out"
    args = [
        "--data",
        str(data),
        "--out",
        str(out),
        "--generate",
        "--clips-per-topology",
        "2",
        "--minutes",
        "5",
        "--config",
        config,
        "train.steps=3",
        "batch_size=2",
        "window=8",
    ]
    assert cpu_recipe.main(args) == 0
    model, _ = load_model(out / "cvae")
    assert model.cfg.num_latents == (8 if config == "cpu_recipe_wide_latent" else 4)
    assert f"`{config}`" in (out / "results.md").read_text()
    res = json.loads((out / "results.json").read_text())
    assert res["steps"] == 3 and res["window"] == 8 and 0 < res["cpu_minutes"] < 5
    models = {(r["split"], r["model"]) for r in res["rows"]}
    for split in ("val_seen", "val_unseen"):
        assert {(split, "cvae"), (split, "rest pose"), (split, "first frame held")} <= models
    assert "first frame held" in (out / "results.md").read_text()
    mtime = (out / "cvae" / "model.safetensors").stat().st_mtime
    assert cpu_recipe.main(args) == 0  # a finished run is evaluated again, not retrained
    assert (out / "cvae" / "model.safetensors").stat().st_mtime == mtime


def test_first_frame_reference_holds_the_first_frame_until_trained(batch):
    """``reference=first_frame``: zero-initialised heads decode every frame as the window's first frame, carried
    rigidly by the input's root; a decode without a reference (retargeting, the flow model) is the rest pose."""
    from topocap_model.losses import targets

    torch.manual_seed(0)
    model = GraphCVAE(cvae_smoke(reference="first_frame", root_motion="position")).eval()
    jm = batch["joint_mask"][:, None, :, None]
    with torch.no_grad():
        out = model(batch, sample=False)
        tgt = targets(batch, out)
        rel = out["global_pos"] - out["global_pos"][:, :, :1]  # about the root: the first frame's, every frame
        first = tgt["global_pos"][:, :1] - tgt["global_pos"][:, :1, :1]
        torch.testing.assert_close(
            torch.where(jm, rel, 0), torch.where(jm, first.expand_as(rel), 0), atol=1e-5, rtol=0
        )
        torch.testing.assert_close(out["global_pos"][:, :, 0], tgt["global_pos"][:, :, 0], atol=1e-5, rtol=0)
        sk = model.skeleton_tokens(batch)
        mu, _ = model.encode(batch, sk)
        rest = model.decode(mu, batch, batch["frame_mask"], sk)  # no reference: the rest pose
        torch.testing.assert_close(
            torch.where(jm, rest["global_pos"], 0), torch.where(jm, sk["rest_pos"][:, None].expand_as(rel), 0)
        )
        # trained heads decode the change since frame 0: that frame stays the input's exactly
        model.head.weight.normal_(std=0.05)  # outputs that differ from frame to frame
        moved = model(batch, sample=False)
        first_pos = torch.where(jm[:, 0], tgt["global_pos"][:, 0], 0)
        torch.testing.assert_close(torch.where(jm[:, 0], moved["global_pos"][:, 0], 0), first_pos, atol=1e-5, rtol=0)
        assert not torch.allclose(moved["global_pos"], out["global_pos"], atol=1e-3)
    # training drops the reference for a fraction of the windows: the decoder learns the rest-pose start too
    model = GraphCVAE(cvae_smoke(reference="first_frame", reference_dropout=1.0, root_motion="position")).train()
    with torch.no_grad():
        dropped = model(batch, sample=False)
    torch.testing.assert_close(
        torch.where(jm, dropped["global_pos"] - dropped["global_pos"][:, :, :1], 0),
        torch.where(jm, (sk["rest_pos"] - sk["rest_pos"][:, :1])[:, None].expand_as(rel), 0),
        atol=1e-5,
        rtol=0,
    )


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(reference="last_frame"), "model.reference must be one of"),
        (dict(reference="first_frame", global_first=False), "needs model.global_first"),
        (dict(reference="first_frame", reference_dropout=1.5), "reference_dropout must be in"),
    ],
)
def test_reference_options_are_checked(kw, message):
    with pytest.raises(ValueError, match=message):
        GraphCVAE(cvae_smoke(**kw))
