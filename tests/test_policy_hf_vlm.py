"""Real VLM backbones, offline: tiny randomly initialised SigLIP, CLIP, Idefics3 (SmolVLM), PaliGemma
and Qwen2-VL models built from their transformers configs, with a tokenizer / processor built
locally and saved to a temp folder; loaded by path (HF_HUB_OFFLINE=1, no downloads)."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file

from h2h.errors import PolicyError
from h2h.policy.config import PhysDexConfig
from h2h.policy.encoders import HFVLMEncoder
from h2h.policy.modeling import PhysDexPolicy
from policy_vlm_helpers import BUILDERS

CAMERAS = ["observation.images.ego", "observation.images.wrist_left"]
FAMILY = {
    "siglip": "two_tower",
    "clip": "two_tower",
    "idefics3": "fused",
    "paligemma": "fused",
    "qwen2vl": "fused",
}
SIZE = {"siglip": 32, "clip": 32, "idefics3": 32, "paligemma": 32, "qwen2vl": 56}


@pytest.fixture(scope="module", params=sorted(BUILDERS))
def backbone(request, tmp_path_factory):
    name = request.param
    return name, BUILDERS[name](tmp_path_factory.mktemp(f"tiny_{name}"))


def _cfg(path, **enc) -> PhysDexConfig:
    return PhysDexConfig.from_dict(
        {
            "horizon": 8,
            "n_action_steps": 4,
            "num_inference_steps": 2,
            "encoder": {"kind": "hf_vlm", "hf_model": str(path), "cameras": CAMERAS} | enc,
            "dit": {"d_model": 32, "n_layers": 1, "n_heads": 2},
            "loss": {"dshkc": False},
        }
    )


def _batch(side: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "images": torch.rand(2, 2, 3, side, side, generator=g),  # (B, V, 3, H, W)
        "instruction": ["synthetic: pour water", "wave both hands"],
        "state": torch.zeros(2, 60),
        "actions": 0.01 * torch.randn(2, 8, 60, generator=g),
        "action_is_pad": torch.zeros(2, 8, dtype=torch.bool),
    }


def test_backbone_forward_train_save_load_select(backbone, tmp_path):
    name, path = backbone
    pol = PhysDexPolicy(_cfg(path))
    enc = pol.encoder
    assert isinstance(enc, HFVLMEncoder) and enc.family == FAMILY[name]
    assert pol.config.encoder.image_size == (SIZE[name], SIZE[name])  # from the processor config
    batch = _batch(SIZE[name])

    ctx = enc(batch["images"], batch["instruction"])
    assert ctx.tokens.shape[0] == 2 and ctx.tokens.shape[-1] == 32 and ctx.mask.shape == ctx.tokens.shape[:2]
    other = enc(torch.rand_like(batch["images"]), batch["instruction"])
    assert not torch.allclose(ctx.tokens, other.tokens)  # the images matter
    if FAMILY[name] == "fused":
        # fusion: the language model's text positions see the image (not two towers run apart)
        ids = enc.processor(
            text=enc._prompts(batch["instruction"], 2),
            images=[list(v) for v in (255 * batch["images"]).byte().permute(0, 1, 3, 4, 2).numpy()],
            return_tensors="pt",
            padding=True,
        )["input_ids"]
        text_pos = (ids != enc.image_token_id) & ctx.mask
        assert not torch.allclose(ctx.tokens[text_pos], other.tokens[text_pos])

    # two optimizer steps: the projection learns, the frozen backbone does not
    torch.nn.init.normal_(pol.dit.head.weight, std=0.1)
    vlm_before = {k: v.clone() for k, v in enc.vlm.state_dict().items()}
    opt = torch.optim.AdamW([p for p in pol.parameters() if p.requires_grad], lr=1e-3)
    for _ in range(2):
        loss, logs = pol(batch)
        assert torch.isfinite(loss)
        opt.zero_grad()
        loss.backward()
        proj = enc.img_proj if FAMILY[name] == "two_tower" else enc.proj
        assert torch.count_nonzero(proj.weight.grad) > 0
        assert all(p.grad is None for p in enc.vlm.parameters())
        opt.step()
    assert all(torch.equal(v, vlm_before[k]) for k, v in enc.vlm.state_dict().items())

    # stored by reference + hash: no backbone weight in the checkpoint
    pol.save_pretrained(tmp_path / "ckpt")
    saved = load_file(str(tmp_path / "ckpt" / "model.safetensors"))
    assert saved and not any(k.startswith("encoder.vlm.") for k in saved)
    assert len(pol.config.encoder.hf_model_sha256) == 64
    back = PhysDexPolicy.from_pretrained(tmp_path / "ckpt")
    noise = torch.randn(2, 8, 60)
    assert torch.equal(
        pol.predict_action_chunk(batch, noise=noise), back.predict_action_chunk(batch, noise=noise)
    )
    obs = {"images": batch["images"][0], "instruction": "synthetic: pour water", "state": torch.zeros(60)}
    back.reset()
    assert back.select_action(obs).shape == (1, 60)


def test_changed_backbone_is_refused(tmp_path):
    path = BUILDERS["siglip"](tmp_path / "siglip")
    pol = PhysDexPolicy(_cfg(path))
    pol.save_pretrained(tmp_path / "ckpt")
    BUILDERS["siglip"](path, image_size=32)  # same architecture...
    w = load_file(str(path / "model.safetensors"))
    from safetensors.torch import save_file

    key = next(k for k in w if k.endswith("weight"))
    w[key] = w[key] + 1.0  # ...different weights
    save_file(w, str(path / "model.safetensors"), metadata={"format": "pt"})
    with pytest.raises(PolicyError, match="changed since this policy was trained"):
        PhysDexPolicy.from_pretrained(tmp_path / "ckpt")


def test_family_is_read_from_the_config_not_the_name(tmp_path):
    """A SmolVLM-architecture folder under a two-tower-sounding name is still a fused VLM."""
    path = BUILDERS["idefics3"](tmp_path / "siglip-clip-lookalike")
    conf = json.loads((path / "config.json").read_text())
    assert "image_token_id" in conf
    assert PhysDexPolicy(_cfg(path)).encoder.family == "fused"


def test_hf_vlm_bad_path_is_a_policy_error(tmp_path):
    with pytest.raises(PolicyError, match="cannot load Hugging Face model"):
        PhysDexPolicy(_cfg(tmp_path / "nope"))
