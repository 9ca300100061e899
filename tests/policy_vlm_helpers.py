"""Tiny randomly initialised VLM backbones built from their transformers configs, saved to a local
folder with a tokenizer and processor built here (no hub downloads), for the policy's offline
backbone tests. Each builder returns the folder."""

from __future__ import annotations

import json
from pathlib import Path

import torch

WORDS = [
    "synthetic:",
    "reach",
    "the",
    "cup",
    "pour",
    "water",
    "into",
    "wave",
    "both",
    "hands",
    "user",
    "assistant",
]
SPECIAL = ["[PAD]", "[UNK]", "<s>", "</s>"]


def _tokenizer(extra_special: list[str], **kwargs):
    """A word-level fast tokenizer over :data:`WORDS` with the given special tokens."""
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    vocab = {w: i for i, w in enumerate(SPECIAL + extra_special + WORDS)}
    tok = Tokenizer(models.WordLevel(vocab, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok,
        pad_token="[PAD]",
        unk_token="[UNK]",
        bos_token="<s>",
        eos_token="</s>",
        **kwargs,
    )
    fast.add_special_tokens({"additional_special_tokens": extra_special})
    return fast


def _text_llama(vocab: int, **over) -> dict:
    return {
        "vocab_size": vocab,
        "hidden_size": 32,
        "intermediate_size": 48,
        "num_hidden_layers": 1,
        "num_attention_heads": 2,
        "num_key_value_heads": 2,
        "max_position_embeddings": 256,
        "pad_token_id": 0,
    } | over


def _vision(image_size: int, patch: int, **over) -> dict:
    return {
        "hidden_size": 32,
        "intermediate_size": 48,
        "num_hidden_layers": 1,
        "num_attention_heads": 2,
        "image_size": image_size,
        "patch_size": patch,
    } | over


def _text(vocab_size: int, **over) -> dict:
    """The tiny text tower of the two-tower (SigLIP, CLIP) models."""
    return {
        "vocab_size": vocab_size,
        "hidden_size": 32,
        "intermediate_size": 37,
        "num_hidden_layers": 1,
        "num_attention_heads": 2,
        "max_position_embeddings": 16,
        "pad_token_id": 0,
    } | over


def _save(model, tok, processor, path: Path) -> Path:  # noqa: ANN001
    """Save a seeded tiny model with its tokenizer and image processor as a pretrained folder."""
    model.save_pretrained(path)
    tok.save_pretrained(path)
    processor.save_pretrained(path)
    return path


def build_siglip(path: Path, image_size: int = 32) -> Path:
    from transformers import SiglipConfig, SiglipImageProcessorPil, SiglipModel

    tok = _tokenizer([])
    cfg = SiglipConfig(
        text_config=_text(len(tok)),
        vision_config=_vision(image_size, 8, intermediate_size=37),
    )
    torch.manual_seed(0)
    processor = SiglipImageProcessorPil(
        size={"height": image_size, "width": image_size}, image_mean=[0.5] * 3, image_std=[0.5] * 3
    )
    return _save(SiglipModel(cfg), tok, processor, path)


def build_clip(path: Path, image_size: int = 32) -> Path:
    from transformers import CLIPConfig, CLIPImageProcessorPil, CLIPModel

    tok = _tokenizer([])
    cfg = CLIPConfig(
        text_config=_text(len(tok), bos_token_id=2, eos_token_id=3),
        vision_config=_vision(image_size, 8, intermediate_size=37),
        projection_dim=16,
    )
    torch.manual_seed(0)
    processor = CLIPImageProcessorPil(
        size={"shortest_edge": image_size},
        crop_size={"height": image_size, "width": image_size},
        image_mean=[0.48145466, 0.4578275, 0.40821073],
        image_std=[0.26862954, 0.26130258, 0.27577711],
    )
    return _save(CLIPModel(cfg), tok, processor, path)


SMOLVLM_TEMPLATE = (
    "{% for message in messages %}{{ message['role'] | capitalize }}:"
    "{% for line in message['content'] %}{% if line['type'] == 'text' %} {{ line['text'] }}"
    "{% elif line['type'] == 'image' %}<image>{% endif %}{% endfor %}<end_of_utterance>\n{% endfor %}"
)


def build_idefics3(path: Path, image_size: int = 32) -> Path:
    """SmolVLM / Idefics3 architecture: SigLIP vision tower, pixel-shuffle connector, Llama LM."""
    from transformers import Idefics3Config, Idefics3ImageProcessorPil, Idefics3Model, Idefics3Processor

    tok = _tokenizer(["<fake_token_around_image>", "<image>", "<end_of_utterance>", "<global-img>"])
    patch, scale = 8, 2
    seq_len = (image_size // patch) ** 2 // scale**2
    cfg = Idefics3Config(
        vision_config=_vision(image_size, patch),
        text_config=_text_llama(len(tok)),
        scale_factor=scale,
        image_token_id=tok.convert_tokens_to_ids("<image>"),
        pad_token_id=0,
    )
    torch.manual_seed(0)
    Idefics3Model(cfg).save_pretrained(path)
    proc = Idefics3Processor(
        Idefics3ImageProcessorPil(
            size={"longest_edge": image_size},
            max_image_size={"longest_edge": image_size},
            do_image_splitting=False,
            image_mean=[0.5] * 3,
            image_std=[0.5] * 3,
        ),
        tok,
        image_seq_len=seq_len,
        chat_template=SMOLVLM_TEMPLATE,
    )
    proc.save_pretrained(path)
    return path


def build_paligemma(path: Path, image_size: int = 32) -> Path:
    """PaliGemma architecture: SigLIP vision tower, linear projector, Gemma LM; no chat template."""
    from transformers import PaliGemmaConfig, PaliGemmaModel, PaliGemmaProcessor, SiglipImageProcessorPil

    tok = _tokenizer(["<image>"])
    patch = 8
    n_img = (image_size // patch) ** 2
    cfg = PaliGemmaConfig(
        vision_config=_vision(image_size, patch, projection_dim=32),
        text_config={
            "model_type": "gemma",
            "vocab_size": len(tok),
            "hidden_size": 32,
            "intermediate_size": 48,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "num_key_value_heads": 1,
            "head_dim": 16,
            "max_position_embeddings": 256,
            "pad_token_id": 0,
        },
        projection_dim=32,
        image_token_id=tok.convert_tokens_to_ids("<image>"),
        pad_token_id=0,
    )
    cfg.vision_config.num_image_tokens = n_img
    cfg.text_config.num_image_tokens = n_img
    torch.manual_seed(0)
    PaliGemmaModel(cfg).save_pretrained(path)
    image_proc = SiglipImageProcessorPil(
        size={"height": image_size, "width": image_size}, image_mean=[0.5] * 3, image_std=[0.5] * 3
    )
    image_proc.image_seq_length = n_img  # as PaliGemma's preprocessor_config.json has it
    PaliGemmaProcessor(image_proc, tok).save_pretrained(path)
    return path


QWEN2VL_TEMPLATE = (
    "{% for message in messages %}<|im_start|>{{ message['role'] }}\n"
    "{% for line in message['content'] %}{% if line['type'] == 'text' %}{{ line['text'] }}"
    "{% elif line['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>{% endif %}{% endfor %}"
    "<|im_end|>\n{% endfor %}"
)


def build_qwen2vl(path: Path, image_size: int = 56) -> Path:
    """Qwen2-VL architecture: ViT with 2x2 patch merger, M-RoPE LM, dynamic image grid."""
    from transformers import Qwen2VLConfig, Qwen2VLImageProcessorPil, Qwen2VLModel, Qwen2VLProcessor

    specials = [
        "<|im_start|>",
        "<|im_end|>",
        "<|vision_start|>",
        "<|vision_end|>",
        "<|image_pad|>",
        "<|video_pad|>",
    ]
    tok = _tokenizer(specials)
    ids = {t: tok.convert_tokens_to_ids(t) for t in specials}
    cfg = Qwen2VLConfig(
        vision_config={
            "depth": 1,
            "embed_dim": 32,
            "hidden_size": 32,
            "num_heads": 2,
            "mlp_ratio": 2,
            "patch_size": 14,
            "spatial_merge_size": 2,
            "temporal_patch_size": 2,
            "in_channels": 3,
        },
        text_config={
            "vocab_size": len(tok),
            "hidden_size": 32,
            "intermediate_size": 48,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "num_key_value_heads": 2,
            "max_position_embeddings": 256,
            "rope_parameters": {"rope_type": "default", "mrope_section": [2, 2, 4], "rope_theta": 10000.0},
            "pad_token_id": 0,
        },
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
        pad_token_id=0,
    )
    torch.manual_seed(0)
    Qwen2VLModel(cfg).save_pretrained(path)
    px = image_size * image_size
    # Saved part by part, as the processor's folder layout: Qwen2VLProcessor itself cannot be
    # built without torchvision (its video processor), which this environment lacks.
    Qwen2VLImageProcessorPil(
        min_pixels=px, max_pixels=px, patch_size=14, merge_size=2, temporal_patch_size=2
    ).save_pretrained(path)
    tok.save_pretrained(path)
    (path / "chat_template.jinja").write_text(QWEN2VL_TEMPLATE)
    (path / "processor_config.json").write_text(json.dumps({"processor_class": Qwen2VLProcessor.__name__}))
    return path


BUILDERS = {
    "siglip": build_siglip,
    "clip": build_clip,
    "idefics3": build_idefics3,
    "paligemma": build_paligemma,
    "qwen2vl": build_qwen2vl,
}
