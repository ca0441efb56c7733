"""Load a policy by HF id or path, or build the tiny random one for local mode.

Everything after model creation goes through a directory in HF format: the tiny
model is built once, saved, and from then on loaded exactly like a 7B model.
"""

from __future__ import annotations

from pathlib import Path

import torch
from transformers import AutoModelForImageTextToText, PreTrainedModel, Qwen2_5_VLConfig
from transformers.models.qwen2_vl import Qwen2VLImageProcessorPil

from r2dist.config import ModelConfig, TinyModelConfig
from r2dist.models.attention import register_sdpa_gqa
from r2dist.models.processor import VisionTextProcessor
from r2dist.models.tokenizer import train_tokenizer

DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


def tiny_model_config(tiny: TinyModelConfig, processor: VisionTextProcessor) -> Qwen2_5_VLConfig:
    """A Qwen2.5-VL config small enough to train on 2 CPUs."""
    tok = processor.tokenizer
    head_dim = tiny.hidden_size // tiny.num_heads
    half = head_dim // 2  # M-RoPE sections (t, h, w) must sum to head_dim / 2
    mrope = [half - 2 * (half * 3 // 8), half * 3 // 8, half * 3 // 8]
    ids = {
        t: tok.convert_tokens_to_ids(t)
        for t in ("<|vision_start|>", "<|vision_end|>", "<|image_pad|>", "<|video_pad|>")
    }
    return Qwen2_5_VLConfig(
        text_config={
            "vocab_size": len(tok),
            "hidden_size": tiny.hidden_size,
            "intermediate_size": tiny.intermediate_size,
            "num_hidden_layers": tiny.num_layers,
            "num_attention_heads": tiny.num_heads,
            "num_key_value_heads": tiny.num_kv_heads,
            "max_position_embeddings": 4096,
            "rope_parameters": {
                "rope_type": "default",
                "rope_theta": 10000.0,
                "mrope_section": mrope,
            },
            "tie_word_embeddings": True,
            "bos_token_id": None,
            "eos_token_id": processor.eos_token_id,
            "pad_token_id": processor.pad_token_id,
        },
        vision_config={
            "depth": tiny.vision_depth,
            "hidden_size": tiny.vision_hidden_size,
            "intermediate_size": 2 * tiny.vision_hidden_size,
            "num_heads": tiny.vision_heads,
            "out_hidden_size": tiny.hidden_size,
            "fullatt_block_indexes": [tiny.vision_depth - 1],
            "window_size": 112,
        },
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        eos_token_id=processor.eos_token_id,
        pad_token_id=processor.pad_token_id,
        tie_word_embeddings=True,
    )


def build_tiny(model_cfg: ModelConfig, corpus: list[str], out_dir: Path, seed: int) -> Path:
    """Train a tokenizer on ``corpus``, build a random tiny Qwen2.5-VL, save both in HF format."""
    tokenizer = train_tokenizer(corpus, model_cfg.tiny.vocab_size)
    image_processor = Qwen2VLImageProcessorPil(
        size={"shortest_edge": model_cfg.min_pixels, "longest_edge": model_cfg.max_pixels}
    )
    processor = VisionTextProcessor(tokenizer, image_processor)
    torch.manual_seed(seed)
    model = AutoModelForImageTextToText.from_config(tiny_model_config(model_cfg.tiny, processor))
    out_dir.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(str(out_dir))
    processor.save_pretrained(out_dir)
    return out_dir


def load_processor(path: str | Path, model_cfg: ModelConfig) -> VisionTextProcessor:
    processor = VisionTextProcessor.from_pretrained(path)
    # The recipe's pixel budget wins over what the checkpoint was saved with.
    processor.image_processor.size = {
        "shortest_edge": model_cfg.min_pixels,
        "longest_edge": model_cfg.max_pixels,
    }
    return processor


def worker_device() -> torch.device:
    """The device a worker process computes on: its (first visible) GPU, else the CPU.

    Ray gives each GPU actor only its own GPU(s), so the current device is the right one.
    """
    if torch.cuda.is_available():
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def load_model(path: str | Path, model_cfg: ModelConfig) -> PreTrainedModel:
    """An HF id or directory; the same call for the tiny and the real models."""
    register_sdpa_gqa()
    model = AutoModelForImageTextToText.from_pretrained(
        str(path),
        dtype=DTYPES[model_cfg.dtype],
        attn_implementation=model_cfg.attn_implementation,
    )
    if model_cfg.gradient_checkpointing:
        model.gradient_checkpointing_enable()
    return model


# Qwen2.5-VL's vision encoder in transformers 5: the patch embedding, the ViT blocks
# and the merger that projects into the language model (``model.visual.merger``).
VISION_TOWER = "model.visual"


def freeze_vision_tower(model: PreTrainedModel) -> None:
    """No gradient (so no optimizer state) for the vision encoder and its merger."""
    model.get_submodule(VISION_TOWER).requires_grad_(False)


def load_policy(path: str | Path, model_cfg: ModelConfig) -> PreTrainedModel:
    """The model a learner trains: ``load_model``, its vision tower frozen under
    ``model.freeze_vision``."""
    model = load_model(path, model_cfg)
    if model_cfg.freeze_vision:
        freeze_vision_tower(model)
    return model
