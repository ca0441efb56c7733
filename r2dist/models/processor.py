"""Turn chat messages plus one image into model inputs, for every model size.

The full Qwen2.5-VL processor cannot be built without torchvision (its video
processor needs it), and torchvision cannot be installed beside the CPU torch.
So r2dist pairs the tokenizer with the PIL image processor and expands
``<|image_pad|>`` itself: one code path for the tiny and the 7B model.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from PIL import Image
from transformers import AutoTokenizer, PreTrainedTokenizerBase
from transformers.models.qwen2_vl import Qwen2VLImageProcessorPil

from r2dist.models.positions import mrope_positions, token_types

IMAGE_PAD = "<|image_pad|>"
# Tokens a policy must never emit: a sampled image pad would break the next
# forward ("image features and image tokens do not match").
VISION_TOKENS = ("<|vision_start|>", "<|vision_end|>", "<|image_pad|>", "<|video_pad|>")


@dataclass
class EncodedPrompt:
    """One prompt ready for the model.

    input_ids: [L]; pixel_values: [P, C*T*ps*ps] patches; image_grid_thw: [1, 3].
    mm_token_type_ids: [L], 1 at the image's tokens; merge_size: patches merged per
    token side, what turns the patch grid into the image's token grid. Both fix
    the prompt's M-RoPE ``positions`` (r2dist.models.positions).
    """

    input_ids: list[int]
    pixel_values: torch.Tensor
    image_grid_thw: torch.Tensor
    mm_token_type_ids: list[int]
    merge_size: int

    @property
    def positions(self) -> torch.Tensor:
        """[3, L] the prompt's M-RoPE positions, as Qwen2.5-VL and vLLM give them."""
        return mrope_positions(self.mm_token_type_ids, self.image_grid_thw, self.merge_size)


class VisionTextProcessor:
    """Tokenizer + image processor with Qwen2.5-VL's image-token expansion."""

    def __init__(
        self, tokenizer: PreTrainedTokenizerBase, image_processor: Qwen2VLImageProcessorPil
    ):
        self.tokenizer = tokenizer
        self.image_processor = image_processor
        self.image_token_id = tokenizer.convert_tokens_to_ids(IMAGE_PAD)
        self.eos_token_id = tokenizer.convert_tokens_to_ids("<|im_end|>")
        self.pad_token_id = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else 0
        self.banned_token_ids = [tokenizer.convert_tokens_to_ids(t) for t in VISION_TOKENS]

    @classmethod
    def from_pretrained(cls, path: str | Path) -> VisionTextProcessor:
        tokenizer = AutoTokenizer.from_pretrained(str(path))
        image_processor = Qwen2VLImageProcessorPil.from_pretrained(str(path))
        return cls(tokenizer, image_processor)

    def save_pretrained(self, path: str | Path) -> None:
        self.tokenizer.save_pretrained(str(path))
        self.image_processor.save_pretrained(str(path))

    def encode_prompt(self, messages: list[dict], image: Image.Image) -> EncodedPrompt:
        """Apply the chat template and expand the image placeholder to its patch count."""
        vision = self.image_processor(images=[image.convert("RGB")], return_tensors="pt")
        grid = vision["image_grid_thw"]
        merge = self.image_processor.merge_size
        num_image_tokens = int(grid.prod().item()) // (merge * merge)
        text = self.tokenizer.apply_chat_template(
            messages, tokenize=False, add_generation_prompt=True
        )
        if text.count(IMAGE_PAD) != 1:
            raise ValueError(
                f"expected one image placeholder in the prompt, got {text.count(IMAGE_PAD)}"
            )
        text = text.replace(IMAGE_PAD, IMAGE_PAD * num_image_tokens)
        ids = self.tokenizer(text, add_special_tokens=False)["input_ids"]
        types = token_types(ids, self.image_token_id)
        return EncodedPrompt(ids, vision["pixel_values"], grid, types, merge)

    def encode_response(self, text: str) -> list[int]:
        """Response tokens as the model must emit them, closed by the end token."""
        return self.tokenizer(text, add_special_tokens=False)["input_ids"] + [self.eos_token_id]

    def decode(self, ids: list[int]) -> str:
        return self.tokenizer.decode(ids, skip_special_tokens=True)
