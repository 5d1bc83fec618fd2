import csv
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

import experiments.diagnostics  # noqa: F401 (registers the true-joints diagnostic, encoder "joints")
from experiments.placeholder_videos import write_placeholder_videos
from mobjaverse.synthetic.topologies import write_unsplit
from topocap_model.checkpoint import load_model
from topocap_model.evaluate import evaluate, evaluate_flow
from topocap_model.flow.context import ContextRefiner
from topocap_model.flow.dit import LatentDiT
from topocap_model.flow.model import zero_motion
from topocap_model.flow.path import RectifiedFlowPath
from topocap_model.flow.sampler import initial_noise, solve
from topocap_model.train import load_config, train

from .helpers import batch_from_clips, make_clips

torch.set_num_threads(1)


def test_context_refiner_shapes_and_masks():
    torch.manual_seed(0)
    ref = ContextRefiner(in_dim=6, dim=16, tokens=4, layers=2, heads=2).eval()
    tok = torch.randn(2, 5, 4, 6)
    visible = torch.tensor([[1, 0, 1, 0, 1], [1, 1, 1, 1, 0]], dtype=torch.bool)
    fm = torch.tensor([[1, 1, 1, 1, 1], [1, 1, 1, 0, 0]], dtype=torch.bool)
    ctx, mask = ref(tok, visible, fm)
    assert ctx.shape == (2, 20, 16) and mask.shape == (2, 20)
    assert mask[1].tolist() == [True] * 12 + [False] * 8
    tok2 = tok.clone()
    tok2[0, 1] += 5.0  # a hidden frame's tokens are replaced by the learnable ones
    tok2[1, 3:] = 99.0  # padded frames are never attended to
    ctx2, _ = ref(tok2, visible, fm)
    assert torch.allclose(ctx[0], ctx2[0], atol=1e-6) and torch.allclose(ctx[1, :12], ctx2[1, :12], atol=1e-6)
    tok2[0, 2] += 1.0  # a visible frame's evidence reaches every token (global attention)
    ctx3, _ = ref(tok2, visible, fm)
    assert (ctx3[0] - ctx2[0]).abs().amax(-1).min() > 0


def test_dit_starts_at_zero_and_masks_padding():
    torch.manual_seed(0)
    dit = LatentDiT(latent_dim=3, num_latents=2, dim=16, depth=2, heads=2)
    x, t = torch.randn(2, 4, 2, 3), torch.rand(2)
    ctx, cmask = torch.randn(2, 5, 16), torch.ones(2, 5, dtype=torch.bool)
    fm = torch.tensor([[1, 1, 1, 1], [1, 1, 0, 0]], dtype=torch.bool)
    assert torch.equal(dit(x, t, ctx, cmask, fm), torch.zeros_like(x))  # adaLN-Zero and a zero output layer
    for p in dit.parameters():  # leave the zero init so that the next checks see a working network
        torch.nn.init.normal_(p, std=0.2)
    v = dit(x, t, ctx, cmask, fm)
    assert v.shape == (2, 4, 2, 3) and v[1, 2:].abs().max() == 0 and v[1, :2].abs().max() > 0
    x2 = x.clone()
    x2[1, 2:] = 50.0
    cmask[1, 3:] = False
    ctx2 = ctx.clone()
    ctx2[1, 3:] = 50.0
    assert torch.allclose(dit(x2, t, ctx2, cmask, fm)[1], dit(x, t, ctx, cmask, fm)[1], atol=1e-5)
    assert not torch.allclose(dit(x, t.flip(0), ctx, cmask, fm), v)  # the flow time conditions the output


def test_rectified_flow_path():
    x0, x1 = torch.randn(3, 4, 2), torch.randn(3, 4, 2)
    path = RectifiedFlowPath()
    s = path.sample(x0, x1, torch.tensor([0.0, 1.0, 0.25]))
    assert torch.equal(s.x_t[0], x0[0]) and torch.equal(s.x_t[1], x1[1])
    assert torch.allclose(s.x_t[2], 0.75 * x0[2] + 0.25 * x1[2]) and torch.equal(s.velocity, x1 - x0)
    t = path.sample_t(1000, "cpu", torch.Generator().manual_seed(0))
    assert 0 < t.min() and t.max() < 1 and abs(float(t.mean()) - 0.5) < 0.03
    with pytest.raises(ValueError, match="do not agree"):
        path.sample(x0, x1[:2], torch.zeros(3))


def test_samplers_deterministic_and_ordered():
    x0 = initial_noise((2, 3), seed=7)
    assert torch.equal(x0, initial_noise((2, 3), seed=7)) and not torch.equal(x0, initial_noise((2, 3), seed=8))
    torch.manual_seed(123)  # the global RNG does not matter
    assert torch.equal(x0, initial_noise((2, 3), seed=7))

    def v(x, t, shift):  # dx/dt = t + shift: x(1) = x0 + 1/2 + shift
        return t[:, None].expand_as(x) + shift

    exact = x0 + 0.5 + 0.1
    heun = solve(v, x0, steps=3, method="heun", shift=0.1)
    euler = solve(v, x0, steps=3, method="euler", shift=0.1)
    assert torch.allclose(heun, exact, atol=1e-6)  # second order: exact for a velocity linear in t
    assert torch.allclose(euler, x0 + 1 / 3 + 0.1, atol=1e-6)  # left Riemann sum of t over 3 steps
    assert torch.equal(solve(v, x0, steps=3, method="heun", shift=0.1), heun)
    with pytest.raises(ValueError, match="unknown sampler"):
        solve(v, x0, method="rk4", shift=0.1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A CVAE and a flow model that overfit three clips (with placeholder videos)."""
    root = tmp_path_factory.mktemp("flow")
    data = write_placeholder_videos(write_unsplit(root / "data", n=3, frames=12))
    common = ["batch_size=3", "window=12", "warmup=10", "ema=0", "log_every=25", "ckpt_every=100000"]
    # the flow model's frozen decoder decodes without an input motion: its CVAE is trained with the decoded root
    mcfg, tcfg = load_config(None, "cvae", ["steps=150", "lr=3e-3", "w_kl=0", "root_motion=decoded", *common])
    train(data, mcfg, tcfg, root / "cvae", progress=False)
    flow = ["steps=150", "lr=2e-3", "frame_dropout=0", f"cvae_checkpoint={root / 'cvae'}"]
    mcfg, tcfg = load_config(None, "flow", [*flow, *common])
    train(data, mcfg, tcfg, root / "flow", progress=False)
    return data, root


def test_flow_overfits_a_few_clips_below_the_baselines(trained):
    data, root = trained
    losses = [float(r["loss"]) for r in csv.DictReader(open(root / "flow" / "log.csv"))]
    assert losses[-1] < 0.6 * losses[0]
    flow, meta = load_model(root / "flow")
    assert meta["model_name"] == "flow" and meta["model_config"]["cvae_config"]["dim"] == 32
    cvae, _ = load_model(root / "cvae")
    recon = evaluate(cvae, data, None, window=12, baselines=True)
    rows = {(r["model"], r["stride"]): r for r in evaluate_flow(flow, data, None, window=12, strides=(1, 4))}
    rest, held = rows[("rest pose", "-")], rows[("first frame held", "-")]
    assert rest["mpjpe"] == pytest.approx(recon[1]["mpjpe"]) and held["mpjpe"] == pytest.approx(recon[2]["mpjpe"])
    for s in (1, 4):
        r = rows[("flow", s)]
        assert r["clips"] == 3 and r["mpjpe"] < 0.7 * min(rest["mpjpe"], held["mpjpe"])
        assert r["mpjpe"] < 1.2 * recon[0]["mpjpe"]  # close to what the CVAE itself reconstructs
    again = {(r["model"], r["stride"]): r for r in evaluate_flow(flow, data, None, window=12, strides=(1,))}
    assert again[("flow", 1)]["mpjpe"] == rows[("flow", 1)]["mpjpe"]  # sampling is seeded


def test_canonical_structure_and_keyframes(trained):
    _, root = trained
    flow, _ = load_model(root / "flow")
    batch = batch_from_clips(make_clips(2, joints=(5, 9), frames=10))
    c = flow.skeleton_context(batch)
    assert c.shape == (2, flow.cvae.cfg.num_latents, flow.cvae.cfg.latent_dim)
    moved = dict(batch, rotations=torch.randn_like(batch["rotations"]), offsets=torch.randn_like(batch["offsets"]))
    assert torch.equal(flow.skeleton_context(moved), c)  # the rig at rest, whatever the motion
    assert not torch.allclose(c[0], c[1])  # different rigs, different tokens
    still = zero_motion(batch, frames=3)
    assert still["rotations"].shape == (2, 3, 9, 4) and still["offsets"].abs().max() == 0
    batch["frame_mask"][1, 7:] = False
    vis = flow.visible_frames(batch, torch.tensor([4, 3]))
    assert vis[0].nonzero().flatten().tolist() == [0, 4, 8] and vis[1].nonzero().flatten().tolist() == [0, 3, 6]


def test_eval_flow_cli_and_resume(trained, tmp_path, capsys):
    from topocap_model.cli import main

    data, root = trained
    capsys.readouterr()
    args = [
        "eval",
        "flow",
        "--data",
        str(data),
        "--checkpoint",
        str(root / "flow"),
        "--strides",
        "1",
        "8",
        "--sampler",
        "euler",
        "--sample-steps",
        "2",
    ]
    assert main(args) == 0
    table = capsys.readouterr().out
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in table.splitlines()[2:]]
    expected = [
        ("flow", "1"),
        ("flow", "8"),
        ("rest pose", "-"),
        ("first frame held", "-"),
        ("first frame, input root", "-"),
    ]
    assert [(r[1], r[2]) for r in rows] == expected
    assert main(args) == 0 and capsys.readouterr().out == table  # seeded: the same table again
    assert main([*args, "--temperature", "1", "0", "--no-baselines"]) == 0
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in capsys.readouterr().out.splitlines()[2:]]
    assert [(r[1], r[2]) for r in rows] == [("flow", "1"), ("flow", "8"), ("flow T=0", "1"), ("flow T=0", "8")]
    # per-clip rows and clip groups are the CVAE's: asked of the flow model they are a clear error, not ignored
    assert main([*args, "--per-clip", str(tmp_path / "clips.csv")]) == 2
    assert "--per-clip" in capsys.readouterr().err and not (tmp_path / "clips.csv").exists()
    run = tmp_path / "flow"
    common = [
        "batch_size=2",
        "window=8",
        "warmup=1",
        "ema=0.5",
        "log_every=1",
        "ckpt_every=100",
        f"cvae_checkpoint={root / 'cvae'}",
    ]
    assert main(["train", "flow", "--data", str(data), "--out", str(run), "--quiet", "steps=2", *common]) == 0
    first = torch.load(run / "last.pt", weights_only=True)
    assert (
        main(["train", "flow", "--data", str(data), "--out", str(run), "--quiet", "--resume", "steps=4", *common]) == 0
    )
    resumed = torch.load(run / "last.pt", weights_only=True)
    assert resumed["step"] == 4 and resumed["model_name"] == "flow"
    assert torch.equal(resumed["model"]["z_std"], first["model"]["z_std"])  # statistics kept, not re-measured
    assert all(torch.equal(resumed["model"][k], first["model"][k]) for k in first["model"] if k.startswith("cvae."))


def test_the_flow_model_works_in_the_camera_heading_frame(trained):
    """A batch's rigs enter the frozen CVAE turned by their video's camera_yaw (flow.heading): the target latent,
    the structural context and the decoding; without a camera, the rigs as they are."""
    from topocap_model.flow.heading import turn_rig

    _, root = trained
    flow, _ = load_model(root / "flow")
    batch = batch_from_clips(make_clips(2, joints=(5, 9), frames=10))
    yaw = torch.tensor([0.7, -1.9])
    seen = dict(batch, camera_yaw=yaw)
    mu, _ = flow.cvae.encode(turn_rig(batch, yaw))
    assert torch.allclose(flow.target_latent(seen) * flow.z_std + flow.z_mean, mu, atol=1e-5)
    assert not torch.allclose(flow.target_latent(seen), flow.target_latent(batch), atol=1e-3)
    assert torch.allclose(
        flow.skeleton_context(turn_rig(batch, yaw)), flow.skeleton_context(flow.in_heading_frame(seen))
    )
    out = flow.decode(mu, seen)
    ref = flow.cvae.decode(mu, turn_rig(batch, yaw), batch["frame_mask"])
    assert torch.allclose(out["local_off"], ref["local_off"]) and torch.allclose(out["local_mat"], ref["local_mat"])
    assert torch.equal(flow.in_heading_frame(batch)["rest_rotations"], batch["rest_rotations"])


def test_the_auxiliary_head_reads_z_from_the_video_and_trains_the_encoder(trained, tmp_path):
    data, root = trained
    common = [
        "batch_size=3",
        "window=12",
        "warmup=10",
        "ema=0",
        "log_every=10",
        "ckpt_every=100000",
        "lr=2e-3",
        "frame_dropout=0",
        f"cvae_checkpoint={root / 'cvae'}",
    ]
    mcfg, tcfg = load_config(None, "flow", ["steps=60", "w_aux=1.0", *common])
    train(data, mcfg, tcfg, tmp_path / "aux", progress=False)
    log = list(csv.DictReader(open(tmp_path / "aux" / "log.csv")))
    aux = [float(r["aux_mse"]) for r in log]
    assert aux[-1] < 0.5 * aux[0]
    assert all(float(r["loss"]) > float(r["velocity_mse"]) for r in log)  # the aux term is in the loss
    flow, meta = load_model(tmp_path / "aux")
    assert meta["model_config"]["w_aux"] == 1.0 and flow.aux_head is not None
    rows = {(r["model"], r["stride"]): r for r in evaluate_flow(flow, data, None, window=12, strides=(1, 4))}
    assert rows[("regress", 1)]["clips"] == 3 and ("regress", 4) in rows
    assert rows[("regress", 1)]["mpjpe"] < rows[("first frame held", "-")]["mpjpe"]
    # the head's loss alone reaches the visual encoder; the velocity loss alone does not reach the head
    from topocap_model.flow.data import VideoWindowDataset, collate_video
    from topocap_model.flow.training import flow_loss

    ds = VideoWindowDataset(data, image_size=flow.cfg.image_size, window=12, random_crop=False)
    batch = collate_video([ds[i] for i in range(3)])
    flow.train()
    cond = flow.condition(batch, flow.visible_frames(batch))
    flow.regress_from_context(cond).square().mean().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in flow.encoder.parameters())
    assert all(p.grad is None for p in flow.dit.parameters())
    flow.zero_grad(set_to_none=True)
    flow.cfg.w_aux = 0.0
    flow_loss(flow, batch, flow.cfg)[0].backward()
    assert all(p.grad is None for p in flow.aux_head.parameters())
    plain, _ = load_model(root / "flow")
    assert plain.aux_head is None and not any(
        r["model"] == "regress" for r in evaluate_flow(plain, data, None, window=12, strides=(1,))
    )
    with pytest.raises(ValueError, match="no regression head"):
        plain.regress(batch)
    from mobjaverse.augment import MotionAugment

    with pytest.raises(ValueError, match="no longer match the video"):
        VideoWindowDataset(data, window=12, augment=MotionAugment(mirror=1.0))
    from mobjaverse.torch_data import epoch_draws
    from topocap_model.flow.training import _loader

    assert len(_loader(data, tcfg, mcfg, None, 0).sampler) == epoch_draws(3, tcfg.batch_size) == 3


def test_sampling_temperature_scales_the_starting_noise(trained):
    data, root = trained
    flow, _ = load_model(root / "flow")
    from topocap_model.flow.data import VideoWindowDataset, collate_video

    ds = VideoWindowDataset(data, image_size=flow.cfg.image_size, window=12, random_crop=False)
    batch = collate_video([ds[i] for i in range(3)])
    cold = flow.sample(batch, seed=1, temperature=0.0)
    assert torch.equal(cold, flow.sample(batch, seed=2, temperature=0.0))  # no noise: the seed does not matter
    assert not torch.equal(flow.sample(batch, seed=1), flow.sample(batch, seed=2))
    cond = flow.condition(batch, flow.visible_frames(batch))
    half = solve(flow.velocity, 0.5 * initial_noise(cold.shape, 1), flow.cfg.sample_steps, flow.cfg.sampler, **cond)
    assert torch.allclose(flow.sample(batch, seed=1, temperature=0.5), half * flow.z_std + flow.z_mean, atol=1e-5)
    flow.cfg.temperature = 0.0  # the config's temperature is the default
    assert torch.equal(flow.sample(batch, seed=5), cold)
    with pytest.raises(ValueError, match="temperature must be >= 0"):
        flow.sample(batch, temperature=-1.0)
    rows = evaluate_flow(flow, data, None, window=12, strides=(1,), temperatures=(1.0, 0.0, None))
    assert [r["model"] for r in rows if r["model"].startswith("flow")] == ["flow", "flow T=0"]
    by = {r["model"]: r for r in rows}
    assert by["flow T=0"]["mpjpe"] != by["flow"]["mpjpe"]


def test_a_flow_model_with_the_keypoint_token_trains_and_reloads(trained, tmp_path):
    data, root = trained
    args = [
        "steps=4",
        "batch_size=3",
        "window=12",
        "warmup=1",
        "ema=0",
        "log_every=2",
        "ckpt_every=100000",
        "encoder_keypoints=3",
        "w_aux=1.0",
        f"cvae_checkpoint={root / 'cvae'}",
    ]
    mcfg, tcfg = load_config(None, "flow", args)
    train(data, mcfg, tcfg, tmp_path / "kp", progress=False)
    flow, meta = load_model(tmp_path / "kp")
    assert meta["model_config"]["encoder_keypoints"] == 3 and flow.encoder.keypoints == 3
    p = flow.cfg.grid**2 + 1
    assert flow.refiner.missing.shape[0] == p and flow.refiner.patch_pos.shape[0] == p
    from topocap_model.flow.data import VideoWindowDataset, collate_video

    ds = VideoWindowDataset(data, image_size=flow.cfg.image_size, window=12, random_crop=False)
    batch = collate_video([ds[i] for i in range(2)])
    assert flow.visual_tokens(batch).shape[2] == p
    cond = flow.conditioning(batch)
    assert cond["context"].shape[1] == 12 * p + flow.cvae.cfg.num_latents
    assert flow.regress(batch, cond=cond).shape == (2, 12, flow.cvae.cfg.num_latents, flow.cvae.cfg.latent_dim)
    rows = evaluate_flow(flow, data, None, window=12, strides=(1,))
    assert all(torch.isfinite(torch.tensor(r["mpjpe"])) for r in rows)


def test_decoded_position_error_of_the_head(trained, tmp_path):
    """The head's z decoded by the frozen CVAE, against the clip: zero-ish for the clip's own latent, larger for a
    wrong one; in training it is logged and its gradient reaches the encoder, not the frozen CVAE."""
    data, root = trained
    from topocap_model.flow.data import VideoWindowDataset, collate_video
    from topocap_model.flow.training import decoded_errors, decoded_position_error, flow_loss

    args = [
        "steps=2",
        "batch_size=3",
        "window=12",
        "warmup=1",
        "ema=0",
        "log_every=1",
        "ckpt_every=100000",
        "w_aux=1.0",
        "w_aux_pos=2.0",
        f"cvae_checkpoint={root / 'cvae'}",
    ]
    mcfg, tcfg = load_config(None, "flow", args)
    train(data, mcfg, tcfg, tmp_path / "pos", progress=False)
    log = list(csv.DictReader(open(tmp_path / "pos" / "log.csv")))
    assert all(float(r["aux_pos"]) > 0 for r in log)
    flow, _ = load_model(tmp_path / "pos")
    ds = VideoWindowDataset(data, image_size=flow.cfg.image_size, window=12, random_crop=False)
    batch = collate_video([ds[i] for i in range(3)])
    with torch.no_grad():
        own = flow.cvae.encode(flow.in_heading_frame(batch))[0]  # the clips' own latents
        err_own = float(decoded_position_error(flow, batch, own))
        err_other = float(decoded_position_error(flow, batch, own.roll(1, 0)))  # another clip's latent
    assert err_own < 0.3 * err_other
    # the pose part: the same decode against the clip moved by a different translation in every frame (the root's
    # offset ramped; the first frame, which sets the window's root shift, unmoved) keeps its pose error and
    # changes the whole error by the travel alone
    moved = dict(batch, offsets=batch["offsets"].clone())
    ramp = torch.arange(moved["offsets"].shape[1], dtype=torch.float32)[None, :, None] * torch.tensor([0.3, -0.1, 0.2])
    moved["offsets"][:, :, 0] += ramp * batch["rest_positions"].norm(dim=-1).amax(1)[:, None, None]
    with torch.no_grad():
        whole, pose = decoded_errors(flow, batch, own)
        whole_m, pose_m = decoded_errors(flow, moved, own)
        _, pose_other = decoded_errors(flow, batch, own.roll(1, 0))
    assert float(whole) == pytest.approx(err_own) and 0 < float(pose) < float(whole)
    assert float(pose_m) == pytest.approx(float(pose), rel=1e-4) and float(whole_m) > 10 * float(whole)
    assert float(pose) < 0.7 * float(pose_other)  # (a tiny CVAE: its poses are less apart than its travels)
    flow.train()
    loss, parts = flow_loss(flow, batch, flow.cfg)
    assert parts["aux_pos"] > 0 and float(loss.detach()) > parts["velocity_mse"] + parts["aux_mse"]
    assert 0 < parts["aux_pose"] < parts["aux_pos"]  # logged beside it (weight 0 here)
    weighted = type(flow)(replace(flow.cfg, w_aux_pose=3.0))
    weighted.load_state_dict(flow.state_dict())
    weighted.train()
    torch.manual_seed(0)
    loss0, parts0 = flow_loss(flow, batch, flow.cfg)
    torch.manual_seed(0)
    loss3, parts3 = flow_loss(weighted, batch, weighted.cfg)
    assert float((loss3 - loss0).detach()) == pytest.approx(3.0 * parts0["aux_pose"], rel=1e-4)
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in flow.encoder.parameters())
    assert all(p.grad is None for p in flow.cvae.parameters())
    for name in ("w_aux_pos", "w_aux_pose"):
        with pytest.raises(ValueError, match=f"{name}=1.0 decodes .* needs w_aux > 0"):
            type(flow)(replace(flow.cfg, **{"w_aux": 0.0, "w_aux_pos": 0.0, "w_aux_pose": 0.0, name: 1.0}))


def test_flow_diagnostics_split_the_error_as_the_evaluation_does(trained, tmp_path, capsys):
    from experiments import flow_diagnostics as D

    data, root = trained
    flow, _ = load_model(root / "flow")
    rows, clips = D.diagnose(flow, data, None, window=12)
    assert clips == 3 and set(rows) == {
        "flow T=0",
        "cvae",
        "rest pose",
        "first frame held",
        "first frame, input root",
    }  # no head: no regress
    table = {
        (r["model"], r["stride"]): r
        for r in evaluate_flow(flow, data, None, window=12, strides=(1,), temperatures=(0.0,))
    }
    for name, key in (
        ("flow T=0", ("flow T=0", 1)),
        ("rest pose", ("rest pose", "-")),
        ("first frame held", ("first frame held", "-")),
    ):
        mpjpe, pose, travel, *along = rows[name]
        want = table[key]
        assert (mpjpe, pose, travel) == pytest.approx((want["mpjpe"], want["pose"], want["travel"]), rel=1e-4)
        # per frame |d| <= |dx| + |dy| + |dz| and each |component| <= |d|; the means keep both
        assert max(along) <= travel + 1e-3 and travel <= sum(along) + 1e-3
    assert rows["cvae"][0] < rows["first frame held"][0]
    out = tmp_path / "diag.md"
    assert D.main(["--data", str(data), "--splits", "all", "--out", str(out), str(root)]) == 0
    lines = out.read_text().splitlines()
    assert len(lines) == 2 + 5 and lines[2].startswith(f"| {root.name} | all | flow T=0 | 3 | ")
    assert capsys.readouterr().out.strip() == out.read_text().strip()


def test_flow_diagnostics_say_how_precisely_z_must_be_read(trained):
    from experiments import flow_diagnostics as D

    data, root = trained
    flow, _ = load_model(root / "flow")
    mu = torch.randn(2, 5, flow.cvae.cfg.num_latents, flow.cvae.cfg.latent_dim)
    fm = torch.ones(2, 5, dtype=torch.bool)
    fm[1, 3:] = False  # the time-mean counts real frames only
    z = D.latent_readings(flow, mu, fm, (0.5,), torch.Generator().manual_seed(0))
    assert list(z) == ["cvae + noise 0.5", "cvae time-mean", "mean z"]
    off = (z["cvae + noise 0.5"] - mu) / flow.z_std  # in each channel's standard deviations
    assert 0.3 < float(off.std()) < 0.7 and not torch.equal(off[0], off[1])
    torch.testing.assert_close(z["cvae time-mean"][1, 4], mu[1, :3].mean(0))
    torch.testing.assert_close(z["cvae time-mean"][0, 0], mu[0].mean(0))
    assert torch.equal(z["mean z"], flow.z_mean.expand_as(mu))
    rows, _ = D.diagnose(flow, data, None, window=12, z_noise=(0.0, 3.0))
    assert rows["cvae + noise 0"] == pytest.approx(rows["cvae"], rel=1e-5)  # no noise: the CVAE's own reading
    assert rows["cvae + noise 3"][1] > rows["cvae"][1]  # a pose read three deviations off is worse
    assert {"cvae time-mean", "mean z"} <= set(rows)


def test_flow_diagnostics_split_z_between_and_within_windows(trained, tmp_path):
    from experiments import flow_diagnostics as D

    g = torch.Generator().manual_seed(0)
    level = torch.randn(3, 1, 2, 4, generator=g)  # each window's own level
    swing = torch.randn(3, 6, 2, 4, generator=g)
    swing = swing - swing.mean(1, keepdim=True)  # frame-to-frame changes about it
    target, fm = level + swing, torch.ones(3, 6, dtype=torch.bool)
    var_b, var_w, err_b, err_w, n = D.latent_parts(target, target, fm).tolist()
    assert n == 3 * 6 * 8 and err_b == err_w == 0
    assert (var_b + var_w) / n == pytest.approx(float(((target - target.mean()) ** 2).mean()), rel=1e-5)
    assert var_w / n == pytest.approx(float((swing**2).mean()), rel=1e-5)
    # the windows' levels read right and no frame-to-frame change: all the error is within, as large as it is
    _, _, err_b, err_w, _ = D.latent_parts(level.expand_as(target), target, fm).tolist()
    assert err_b == pytest.approx(0, abs=1e-9) and err_w == pytest.approx(var_w, rel=1e-5)
    fm[0, 4:] = False  # padded frames count for nothing
    _, var_w2, *_ = D.latent_parts(target, target + 100 * (~fm)[:, :, None, None], fm).tolist()
    assert var_w2 < var_w
    data, root = trained
    flow, _ = load_model(root / "flow")
    rows = D.diagnose_latents(flow, data, None, window=12)
    assert list(rows) == ["flow T=0"] and rows["flow T=0"][2] + rows["flow T=0"][3] > 0
    out = tmp_path / "diag.md"
    assert D.main(["--data", str(data), "--splits", "all", "--latent-parts", "--out", str(out), str(root)]) == 0
    lines = out.read_text().splitlines()
    assert len(lines) == 2 + 5 + 1 + 2 + 1 and lines[-1].startswith(f"| {root.name} | all | flow T=0 | ")


def test_video_windows_carry_their_joints_as_the_camera_sees_them(tmp_path):
    from mobjaverse.render.cameras import Camera
    from mobjaverse.shards import ShardReader
    from topocap_model.flow.data import VideoWindowDataset, collate_video

    data = write_placeholder_videos(write_unsplit(tmp_path / "d", n=3, frames=12), camera=True)
    clips = ShardReader(data, "clips", cache_dir=None)
    videos = ShardReader(data, "videos", cache_dir=None)
    ds = VideoWindowDataset(data, image_size=16, window=7, random_crop=True, seed=4, joints=True)
    items = [ds[i] for i in range(3)]
    assert any(it["start"] > 0 for it in items)  # random windows: the camera sees the window's own frames
    for i, it in enumerate(items):
        clip = clips.clip(it["clip_id"])
        cam_json = json.loads(videos.raw_row(i)["camera"])
        cam = Camera(np.array(cam_json["pose"]), cam_json["focal_px"], cam_json["size"], 0.1, 100.0)
        want = cam.camera_points(clip.world()[1][it["start"] : it["start"] + 7])
        np.testing.assert_allclose(it["joints_camera"], want, rtol=1e-5, atol=1e-5)
        assert it["focal"] == pytest.approx(2 * cam_json["focal_px"] / cam_json["size"])
        assert (it["joints_camera"][..., 2] < 0).all()  # the placeholder camera sees every joint in front of it
    batch = collate_video(items)
    nj = batch["num_joints"].tolist()
    assert batch["joints_camera"].shape == (3, 7, max(nj), 3) and batch["focal"].shape == (3,)
    for k, j in enumerate(nj):
        assert torch.equal(batch["joints_camera"][k, :, :j], torch.from_numpy(items[k]["joints_camera"]))
        assert batch["joints_camera"][k, :, j:].abs().sum() == 0
    assert "joints_camera" not in collate_video([VideoWindowDataset(data, window=7)[0]])  # only when asked
    # a video whose camera is unknown cannot give the joints: the error names it
    blind = write_placeholder_videos(write_unsplit(tmp_path / "e", n=2, frames=8))
    with pytest.raises(ValueError, match=r"video .*/0: its camera records no pose"):
        VideoWindowDataset(blind, window=6, joints=True)[0]


def test_a_flow_model_reading_the_true_joints_trains_and_evaluates(trained, tmp_path):
    """``model.encoder=joints``: the tokens come from the joints, not the frames; it trains, evaluates with the
    usual table, and refuses what it cannot read (a video alone, cached features)."""
    from topocap_model.flow.data import VideoWindowDataset, collate_video
    from topocap_model.flow.model import TopoCapFlow

    _, root = trained
    data = write_placeholder_videos(write_unsplit(tmp_path / "d", n=3, frames=12), camera=True)
    args = [
        "steps=30",
        "batch_size=3",
        "window=12",
        "warmup=1",
        "ema=0",
        "log_every=5",
        "ckpt_every=100000",
        "encoder=joints",
        "joint_depth=true",
        "w_aux=1.0",
        "w_aux_pos=1.0",
        f"cvae_checkpoint={root / 'cvae'}",
    ]
    mcfg, tcfg = load_config(None, "flow", args)
    train(data, mcfg, tcfg, tmp_path / "joints", progress=False)
    losses = [float(r["loss"]) for r in csv.DictReader(open(tmp_path / "joints" / "log.csv"))]
    assert losses[-1] < losses[0]
    flow, meta = load_model(tmp_path / "joints")
    assert meta["model_config"]["encoder"] == "joints" and flow.encoder.reads == "joints" and flow.encoder.depth
    ds = VideoWindowDataset(data, image_size=flow.cfg.image_size, window=12, random_crop=False, joints=True)
    batch = collate_video([ds[i] for i in range(3)])
    tokens = flow.visual_tokens(batch)
    assert tokens.shape == (3, 12, flow.cfg.grid**2, flow.cfg.encoder_width)
    # the frames are not read; the joints are
    assert torch.equal(flow.visual_tokens(dict(batch, frames=torch.zeros_like(batch["frames"]))), tokens)
    moved = batch["joints_camera"].clone()
    moved[0, 5:, 2] += 0.5  # the first clip's joints step back from the camera halfway through
    changed = flow.visual_tokens(dict(batch, joints_camera=moved))
    assert torch.allclose(changed[1:], tokens[1:]) and torch.allclose(changed[0, :5], tokens[0, :5])
    assert not torch.allclose(changed[0, 5:], tokens[0, 5:], atol=1e-4)
    rows = evaluate_flow(flow, data, None, window=12, strides=(1, 4))
    assert {r["model"] for r in rows} >= {"flow", "regress", "rest pose"}
    assert all(np.isfinite(r["mpjpe"]) for r in rows)
    frames_only = {k: v for k, v in batch.items() if k not in ("joints_camera", "focal")}
    with pytest.raises(ValueError, match="true joints .*not a user's video"):
        flow.sample(frames_only)
    with pytest.raises(ValueError, match="cached_features"):
        TopoCapFlow(replace(flow.cfg, cached_features=True))
    # joint_noise_px: pixels of the frames the model reads, turned into normalised image units (2 across)
    assert TopoCapFlow(replace(flow.cfg, joint_noise_px=4.0)).encoder.noise == pytest.approx(8.0 / flow.cfg.image_size)


def test_joint_location_error_counts_frames_with_evidence_and_joints_in_view():
    from topocap_model.flow.locate import joint_location_error
    from topocap_model.visual.joints import image_coordinates

    g = torch.Generator().manual_seed(0)
    cam = torch.randn(2, 4, 3, 3, generator=g) * 0.2 + torch.tensor([0.0, 0.0, -2.0])
    cam[1, 2, 1, 2] = 0.5  # behind the camera: not counted
    batch = {
        "joints_camera": cam,
        "focal": torch.tensor([1.5, 2.0]),
        "joint_mask": torch.tensor([[True, True, True], [True, True, False]]),
    }
    visible = torch.tensor([[True, False, True, True], [True, True, True, False]])
    uv = image_coordinates(cam, batch["focal"][:, None, None])
    assert float(joint_location_error(uv, batch, visible)) == 0.0
    wrong = uv.clone()
    wrong[0, 1] += 5.0  # a frame without evidence
    wrong[1, :, 2] += 5.0  # a padding joint
    wrong[1, 2, 1] += 5.0  # the joint behind the camera
    wrong[1, 3] += 5.0  # another frame without evidence
    assert float(joint_location_error(wrong, batch, visible)) == 0.0
    wrong[0, 0, 0, 0] += 0.3  # one counted joint off by 0.3: 0.09 over the 3 + 3 + 3 + 2 + 1 + 2 counted joints
    assert float(joint_location_error(wrong, batch, visible)) == pytest.approx(0.09 / 14)
    # in_frame: a joint whose true place is outside the frame is not counted either
    cam[0, 0, 0, 0] = 5.0  # far to the right of the frame
    uv = image_coordinates(cam, batch["focal"][:, None, None])
    assert uv[0, 0, 0, 0] > 1 and float(
        joint_location_error(uv + 0.1, batch, visible, in_frame=True)
    ) == pytest.approx(0.02)
    off = uv.clone()
    off[0, 0, 0] += 3.0
    assert float(joint_location_error(off, batch, visible, in_frame=True)) == 0.0
    assert float(joint_location_error(off, batch, visible)) == pytest.approx(2 * 9.0 / 14)  # 3 in u and in v


def test_the_keyframe_warmup_shows_every_frame_first(trained):
    from topocap_model.flow.training import keyframe_schedule, keyframe_visibility

    _, root = trained
    flow, _ = load_model(root / "flow")
    cfg = replace(flow.cfg, keyframe_strides=[4, 8], frame_dropout=0.5, keyframe_warmup=0.25)
    early = keyframe_schedule(cfg, 0.1)
    assert early.keyframe_strides == [1] and early.frame_dropout == 0.0 and early.dim == cfg.dim
    assert cfg.keyframe_strides == [4, 8]  # the run's own config is not changed
    assert keyframe_schedule(cfg, 0.25) is cfg and keyframe_schedule(cfg, 0.9) is cfg
    assert keyframe_schedule(replace(cfg, keyframe_warmup=0.0), 0.0).keyframe_strides == [4, 8]
    batch = batch_from_clips(make_clips(3, joints=(5, 9), frames=12))
    batch["frame_mask"][2, 9:] = False
    torch.manual_seed(0)
    assert torch.equal(keyframe_visibility(flow, batch, early), batch["frame_mask"])  # every real frame
    late = keyframe_visibility(flow, batch, cfg)
    assert late.sum() < 0.3 * batch["frame_mask"].sum()  # strides 4 and 8, half of those dropped
    with pytest.raises(ValueError, match="keyframe_warmup"):
        type(flow)(replace(flow.cfg, keyframe_warmup=1.5))


def test_the_keyframe_ramp_brings_the_strides_in_gradually(trained):
    from topocap_model.flow.training import keyframe_schedule, keyframe_visibility

    _, root = trained
    flow, _ = load_model(root / "flow")
    cfg = replace(flow.cfg, keyframe_strides=[8], frame_dropout=0.0, keyframe_warmup=0.2, keyframe_ramp=0.4)
    assert keyframe_schedule(cfg, 0.1).keyframe_strides == [1]  # the warm-up
    shares = [keyframe_schedule(cfg, d).keyframe_dense for d in (0.2, 0.3, 0.4, 0.5)]
    assert shares == pytest.approx([1.0, 0.75, 0.5, 0.25])  # from every clip dense down to none over the ramp
    assert keyframe_schedule(cfg, 0.3).keyframe_strides == [8] and keyframe_schedule(cfg, 0.6) is cfg
    mixed = replace(cfg, keyframe_dense=0.5)
    assert keyframe_schedule(mixed, 0.4).keyframe_dense == pytest.approx(0.75)  # down to the share set
    assert keyframe_schedule(mixed, 0.9) is mixed

    batch = batch_from_clips(make_clips(64, joints=(5,), frames=16))
    fm = batch["frame_mask"]
    torch.manual_seed(0)
    vis = keyframe_visibility(flow, batch, mixed)
    dense = (vis == fm).all(1)  # a clip at stride 8 shows 2 of its 16 frames; a dense one all of them
    assert torch.equal(vis[~dense].sum(1), torch.full(((~dense).sum(),), 2))
    assert 16 <= dense.sum() <= 48  # about half of the 64 clips
    torch.manual_seed(0)
    assert (keyframe_visibility(flow, batch, replace(cfg, keyframe_dense=1.0)) == fm).all()
    for bad in (dict(keyframe_ramp=-0.1), dict(keyframe_dense=1.5)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            type(flow)(replace(flow.cfg, **bad))


def test_the_training_loop_follows_the_models_schedule(trained, tmp_path, monkeypatch, caplog):
    from topocap_model import registry
    from topocap_model.flow import training

    data, root = trained
    seen = []

    def recording_step(net, batch, cfg):
        seen.append((list(cfg.keyframe_strides), cfg.frame_dropout))
        return training.flow_loss(net, batch, cfg)

    monkeypatch.setattr(registry, "get", lambda name: replace(training.SPEC, step=recording_step))
    args = [
        "steps=8",
        "batch_size=3",
        "window=12",
        "warmup=1",
        "ema=0",
        "log_every=4",
        "ckpt_every=100000",
        "keyframe_strides=[4]",
        "frame_dropout=0.2",
        "keyframe_warmup=0.5",
        f"cvae_checkpoint={root / 'cvae'}",
    ]
    mcfg, tcfg = load_config(None, "flow", args)
    with caplog.at_level("INFO", logger="topocap_model.train"):
        train(data, mcfg, tcfg, tmp_path / "warm", progress=False)
    assert seen == [([1], 0.0)] * 4 + [([4], 0.2)] * 4  # steps 0-3 are the first half of the budget
    assert "step 4 (50% of the budget): training on the model config as set" in caplog.text
    assert json.loads((tmp_path / "warm" / "config.json").read_text())["model_config"]["keyframe_strides"] == [4]


def test_a_flow_model_with_the_keypoint_encoder_learns_where_the_joints_are(trained, tmp_path):
    """``model.encoder=keypoints`` with ``w_keypoints``: the detector's error falls in training, its detections
    come with every conditioning, the flow losses and the keypoint loss reach the backbone, and it reads frames and
    the rig alone (a user's video), so that it samples without the joints; bad combinations are refused."""
    from topocap_model.flow.data import VideoWindowDataset, collate_video
    from topocap_model.flow.model import TopoCapFlow
    from topocap_model.flow.training import flow_loss

    _, root = trained
    data = write_placeholder_videos(write_unsplit(tmp_path / "d", n=3, frames=12), camera=True)
    args = [
        "steps=40",
        "batch_size=3",
        "window=12",
        "warmup=1",
        "ema=0",
        "log_every=5",
        "ckpt_every=100000",
        "encoder=keypoints",
        "w_keypoints=10",
        "w_aux=1.0",
        f"cvae_checkpoint={root / 'cvae'}",
    ]
    mcfg, tcfg = load_config(None, "flow", args)
    train(data, mcfg, tcfg, tmp_path / "kp", progress=False)
    log = list(csv.DictReader(open(tmp_path / "kp" / "log.csv")))
    assert float(log[-1]["keypoints"]) < float(log[0]["keypoints"])  # it learns where the joints are
    flow, meta = load_model(tmp_path / "kp")
    assert meta["model_config"]["encoder"] == "keypoints" and flow.encoder.reads == "frames_and_rig"
    ds = VideoWindowDataset(data, image_size=flow.cfg.image_size, window=12, random_crop=False, joints=True)
    batch = collate_video([ds[i] for i in range(3)])
    extras: dict = {}
    tokens = flow.visual_tokens(batch, extras)
    assert tokens.shape == (3, 12, 2 * flow.cfg.grid**2, flow.cfg.encoder_width)
    assert extras["keypoints"].shape == (3, 12, int(batch["num_joints"].max()), 4)
    # the frames are read: another video gives other tokens
    assert not torch.allclose(flow.visual_tokens(dict(batch, frames=batch["frames"].flip(2))), tokens, atol=1e-4)
    flow.train()
    flow.zero_grad()
    loss, parts = flow_loss(flow, batch, flow.cfg)
    assert parts["keypoints"] > 0 and parts["aux_mse"] > 0
    loss.backward()
    assert flow.encoder.keys.weight.grad.abs().sum() > 0 and flow.encoder.backbone.net[0].weight.grad.abs().sum() > 0
    flow.zero_grad()
    loss, _ = flow_loss(flow, batch, replace(flow.cfg, w_keypoints=0.0))  # the flow's own losses reach it too
    loss.backward()
    assert flow.encoder.query[1].weight.grad.abs().sum() > 0
    flow.eval()
    frames_only = {k: v for k, v in batch.items() if k not in ("joints_camera", "focal")}
    assert torch.isfinite(flow.sample(frames_only)).all()  # no joints needed to read a video
    rows = evaluate_flow(flow, data, None, window=12, strides=(1, 4))
    assert {r["model"] for r in rows} >= {"flow", "regress", "rest pose"}
    with pytest.raises(ValueError, match="cached_features"):
        TopoCapFlow(replace(flow.cfg, cached_features=True))
    with pytest.raises(ValueError, match="w_keypoints .*encoder=keypoints"):
        TopoCapFlow(replace(flow.cfg, encoder="builtin"))
    # the diagnostics' table of the detections, and its measure: a perfect detector is 0 px off
    from experiments import flow_diagnostics as D
    from topocap_model.visual.joints import image_coordinates

    k = D.diagnose_keypoints(flow, data, None, window=12)
    assert k["clips"] == 3 and k["joints"] > 0 and k["mean_px"] > 0 and k["centroid_px"] > 0
    plain = flow.visual_tokens

    def perfect(b, extras=None):
        out = plain(b, extras)
        extras["keypoints"][..., :2] = image_coordinates(b["joints_camera"].float(), b["focal"][:, None, None])
        return out

    flow.visual_tokens = perfect
    k = D.diagnose_keypoints(flow, data, None, window=12)
    assert k["mean_px"] == pytest.approx(0, abs=1e-4) and k["within_2px"] == 1.0 and k["centroid_px"] > 0
    out = tmp_path / "kp.md"
    args = ["--data", str(data), "--splits", "all", "--keypoints", "--out", str(out), str(tmp_path / "kp")]
    assert D.main(args) == 0
    assert out.read_text().splitlines()[-1].startswith("| kp | all | 3 | ")
    with pytest.raises(ValueError, match="finds no joints"):
        D.diagnose_keypoints(load_model(root / "flow")[0], data, None, window=12)
