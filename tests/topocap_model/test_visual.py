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
