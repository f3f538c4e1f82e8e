"""The core pipeline on every device this machine has: CPU always, CUDA where present (skipped
otherwise). Inputs are CPU tensors, as a user passes them; the models move them to their device."""
import pytest
import torch

from purposer_lite.autoencoder import MotionVQ, VQConfig
from purposer_lite.conditioning import TARGET_DIM, Conditions, with_target_codes
from purposer_lite.gpt import GPTConfig, PurposerGPT
from purposer_lite.generate import generate
from purposer_lite.sampling import sample

DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(),
                                                               reason="no CUDA device on this machine"))]


@pytest.mark.parametrize("device", DEVICES)
def test_encode_sample_decode_on_device(device, debug_dataset):
    torch.manual_seed(0)
    vq = MotionVQ(VQConfig(width=32, blocks=1, groups=2, codes=16, code_dim=4)).to(device).eval()
    d = debug_dataset.test
    idx = vq.encode(d["root"][:2], d["rot6d"][:2])                 # CPU motion, model on `device`
    assert idx.device.type == device and idx.shape == (2, d["root"].shape[1] // 2, 2)
    root, rot6d = vq.decode(idx)
    assert root.shape == (2, d["root"].shape[1], 3) and torch.isfinite(root).all()
    cfg = GPTConfig.interaction(groups=2, codes=16, steps=idx.shape[1], n_layer=1, n_head=2, n_embd=32)
    gpt = PurposerGPT(cfg).to(device)
    cond = Conditions(points=d["points"][:2], point_labels=d["point_labels"][:2].long(), action=d["action"][:2],
                      target=torch.zeros(2, idx.shape[1], TARGET_DIM),
                      target_mask=torch.zeros(2, idx.shape[1], dtype=torch.bool))
    cond.target_mask[:, -1] = True
    cond = with_target_codes(cond, vq, d["root"][:2, -1], d["rot6d"][:2, -1])      # CPU poses, model on `device`
    out = sample(gpt, cond, k=2, observed=idx[:, :1].cpu(), seed=0, vq=vq)
    assert out.shape == (4, idx.shape[1], 2) and out.device.type == device
    assert torch.equal(out.cpu(), sample(gpt, cond, k=2, observed=idx[:, :1].cpu(), seed=0, vq=vq).cpu())   # by seed
    r, q = generate(gpt, vq, cond, k=1, observed=idx[:, :1].cpu(), seed=0)
    assert r.device.type == "cpu" and r.shape == (2, d["root"].shape[1], 3)
