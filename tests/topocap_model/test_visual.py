import numpy as np
import pytest
import torch

from topocap_model.visual import build_encoder, frames_to_tensor

torch.set_num_threads(1)


def test_frames_to_tensor_and_builtin_encoder():
    frames = np.random.default_rng(0).integers(0, 256, (3, 40, 50, 3), dtype=np.uint8)
    x = frames_to_tensor(frames, 32)
    assert x.shape == (3, 3, 32, 32) and 0 <= float(x.min()) and float(x.max()) <= 1
    enc = build_encoder("builtin", grid=2, width=24)
    tok = enc(x)
    assert tok.shape == (3, 4, 24) and not enc.frozen
    tok.sum().backward()
    assert all(p.grad is not None for p in enc.parameters())
    with pytest.raises(ValueError, match="shape"):
        frames_to_tensor(frames[0], 32)
    with pytest.raises(ValueError, match="unknown visual encoder"):
        build_encoder("clip", grid=2)


def test_dinov2_from_a_local_folder(tmp_path):
    transformers = pytest.importorskip("transformers")
    cfg = transformers.Dinov2Config(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
                                    patch_size=8, image_size=32)  # fmt: skip
    torch.manual_seed(0)
    transformers.Dinov2Model(cfg).save_pretrained(tmp_path / "dino")
    enc = build_encoder("dinov2", grid=2, path=str(tmp_path / "dino"))
    assert enc.frozen and enc.out_dim == 32 and not list(enc.parameters())  # nothing for the optimiser
    assert enc.state_dict() == {}  # its weights stay in their folder, not in our checkpoints
    x = torch.rand(2, 3, 40, 40)
    tok = enc(x)
    assert tok.shape == (2, 4, 32) and torch.isfinite(tok).all()
    assert torch.equal(enc(x), tok)  # frozen, eval mode: deterministic
    with pytest.raises(ValueError, match="encoder_path"):
        build_encoder("dinov2", grid=2)
    with pytest.raises(FileNotFoundError, match="no config.json"):
        build_encoder("dinov2", grid=2, path=str(tmp_path))


def test_feature_cache_feeds_flow_training(tmp_path, capsys):
    transformers = pytest.importorskip("transformers")
    from mobjaverse.shards import ShardReader
    from topocap_model.checkpoint import load_model
    from topocap_model.cli import main
    from topocap_model.experiments.placeholder_videos import write_placeholder_videos
    from topocap_model.experiments.synthetic_data import write_unsplit
    from topocap_model.flow.data import VideoWindowDataset, collate_video

    cfg = transformers.Dinov2Config(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32,
                                    patch_size=8, image_size=32)  # fmt: skip
    torch.manual_seed(0)
    transformers.Dinov2Model(cfg).save_pretrained(tmp_path / "dino")
    data = write_placeholder_videos(write_unsplit(tmp_path / "d", n=2, frames=8))
    args = ["features", "--data", str(data), "--encoder-path", str(tmp_path / "dino"), "--grid", "2",
            "--image-size", "32", "--quiet"]  # fmt: skip
    assert main(args) == 0 and "features of 2 videos" in capsys.readouterr().out
    assert main(args) == 0 and "features of 0 videos" in capsys.readouterr().out  # finished tasks are skipped
    feats = ShardReader(data, "features", cache_dir=None)
    row = feats.raw_row(0)
    assert (row["num_frames"], row["num_tokens"], row["dim"]) == (8, 4, 16) and row["encoder"] == "dinov2:dino"
    ds = VideoWindowDataset(data, use_features=True, window=6, random_crop=False)
    batch = collate_video([ds[0], ds[1]])
    assert batch["features"].shape == (2, 6, 4, 16) and "frames" not in batch
    videos = ShardReader(data, "videos", cache_dir=None)
    by_video = {videos.raw_row(k)["video_id"]: videos.raw_row(k)["camera"] for k in range(len(videos))}
    assert ds.cameras == [by_video[feats.raw_row(k)["video_id"]] for k in range(len(feats))]  # each row's camera
    run = tmp_path / "cvae"
    common = ["batch_size=2", "window=6", "warmup=1", "ckpt_every=100", "log_every=1"]
    assert main(["train", "cvae", "--data", str(data), "--out", str(run), "--quiet", "steps=2", *common]) == 0
    flow = ["train", "flow", "--data", str(data), "--out", str(tmp_path / "flow"), "--quiet", "steps=2",
            f"cvae_checkpoint={run}", "encoder=dinov2", f"encoder_path={tmp_path / 'dino'}", "grid=2",
            "image_size=32", "cached_features=true", *common]  # fmt: skip
    assert main(flow) == 0
    model, meta = load_model(tmp_path / "flow")
    assert meta["model_config"]["cached_features"] and model.encoder.frozen
    assert not any(k.startswith("encoder.") for k in model.state_dict())  # the backbone stays in its folder
