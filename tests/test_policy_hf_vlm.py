"""HF VLM encoder path: a tiny randomly initialised SigLIP saved to a temp dir, loaded by path."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(scope="module")
def tiny_siglip_dir(tmp_path_factory):
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast, SiglipConfig, SiglipModel

    path = tmp_path_factory.mktemp("tiny_siglip")
    words = ["[PAD]", "[UNK]", "pour", "water", "into", "the", "cup", "wave", "hands", "synthetic:"]
    tok = Tokenizer(models.WordLevel({w: i for i, w in enumerate(words)}, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="[PAD]", unk_token="[UNK]").save_pretrained(path)
    cfg = SiglipConfig(
        text_config={
            "vocab_size": len(words),
            "hidden_size": 32,
            "intermediate_size": 37,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "max_position_embeddings": 16,
            "pad_token_id": 0,
        },
        vision_config={
            "hidden_size": 32,
            "intermediate_size": 37,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "image_size": 32,
            "patch_size": 8,
        },
    )
    torch.manual_seed(0)
    SiglipModel(cfg).save_pretrained(path)
    return path


def _cfg(path):
    from h2h.policy.config import PhysDexConfig

    return PhysDexConfig.from_dict(
        {
            "horizon": 8,
            "n_action_steps": 4,
            "encoder": {"kind": "hf_vlm", "hf_model": str(path), "image_size": [32, 32]},
            "dit": {"d_model": 32, "n_layers": 1, "n_heads": 2},
            "loss": {"dshkc": False},
        }
    )


def test_hf_vlm_encoder_tokens_and_training_step(tiny_siglip_dir, tmp_path):
    from h2h.policy.encoders import HFVLMEncoder
    from h2h.policy.modeling import PhysDexPolicy

    pol = PhysDexPolicy(_cfg(tiny_siglip_dir))
    enc = pol.encoder
    assert isinstance(enc, HFVLMEncoder) and enc.dual_tower
    img = torch.rand(2, 3, 48, 48)  # resized to 32x32 -> 16 patches
    tokens = enc(img, ["pour water into the cup", "wave hands"])
    assert tokens.shape == (2, enc.max_text_tokens + 16, 32)
    a = enc(img, ["pour water", "pour water"])
    assert not torch.allclose(a[0], enc(torch.rand(2, 3, 32, 32), ["pour water", "pour water"])[0])
    assert not torch.allclose(a[0, :4], enc(img, ["wave hands", "wave hands"])[0, :4])

    batch = {
        "image": img,
        "instruction": ["pour water", "wave hands"],
        "state": torch.zeros(2, 60),
        "actions": 0.01 * torch.randn(2, 8, 60),
        "action_is_pad": torch.zeros(2, 8, dtype=torch.bool),
    }
    torch.nn.init.normal_(pol.dit.head.weight, std=0.1)
    loss, _ = pol(batch)
    loss.backward()
    assert all(p.grad is None for p in enc.vlm.parameters())  # frozen VLM
    assert enc.img_proj.weight.grad is not None and torch.count_nonzero(enc.img_proj.weight.grad) > 0

    pol.save_pretrained(tmp_path / "ckpt")
    back = PhysDexPolicy.from_pretrained(tmp_path / "ckpt")
    noise = torch.randn(2, 8, 60)
    assert torch.equal(
        pol.predict_action_chunk(batch, noise=noise), back.predict_action_chunk(batch, noise=noise)
    )


def test_hf_vlm_bad_path_is_a_policy_error(tmp_path):
    from h2h.errors import PolicyError
    from h2h.policy.modeling import PhysDexPolicy

    with pytest.raises(PolicyError, match="cannot load Hugging Face model"):
        PhysDexPolicy(_cfg(tmp_path / "nope"))
