"""Qwen2.5-VL's 3-D rotary positions (M-RoPE), computed by r2dist for every HF forward.

Qwen2.5-VL was trained with, and vLLM samples under, M-RoPE: an image's tokens take
(t, h, w) grid coordinates and the text after the image resumes at the image's
start + max(h, w), so a prompt's positions end below its length (the "rope
delta"). transformers derives them only when given ``mm_token_type_ids`` and, in
a cached forward, from a delta it keeps on the model for one batch; r2dist
builds them itself per prompt and passes ``position_ids`` explicitly, so that
left padding, right padding, prefix caches gathered out to other rows and
``generate``'s decode steps all see the positions vLLM uses.

The result equals ``Qwen2_5_VLModel.get_rope_index`` on the prompt alone
(tests/test_mrope.py); only still images are supported (r2dist has no video).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch

TEXT, IMAGE = 0, 1  # transformers' mm_token_type_ids values


def token_types(input_ids: Sequence[int], image_token_id: int) -> list[int]:
    """``mm_token_type_ids`` of one prompt: 1 at the image's placeholder tokens, else 0."""
    return [IMAGE if t == image_token_id else TEXT for t in input_ids]


def mrope_positions(
    mm_token_type_ids: Sequence[int], image_grid_thw: torch.Tensor, merge_size: int
) -> torch.Tensor:
    """[3, L] (t, h, w) positions of one prompt; ``image_grid_thw`` [num images, 3] in patches."""
    grids = iter(image_grid_thw.tolist())
    parts, start = [], 0
    for kind, run in itertools.groupby(mm_token_type_ids):
        count = len(list(run))
        if kind == TEXT:
            parts.append(torch.arange(count).expand(3, -1) + start)
            start += count
            continue
        if kind != IMAGE:
            raise ValueError(f"token type {kind}: only text (0) and still images (1) are supported")
        t, h, w = next(grids)
        h, w = h // merge_size, w // merge_size
        if t * h * w != count:
            raise ValueError(f"an image of grid {t}x{h}x{w} tokens has {count} placeholder tokens")
        axes = torch.meshgrid(torch.arange(t), torch.arange(h), torch.arange(w), indexing="ij")
        parts.append(torch.stack(axes).reshape(3, -1) + start)
        start += max(h, w)
    return torch.cat(parts, dim=1) if parts else torch.zeros((3, 0), dtype=torch.long)


def following(positions: torch.Tensor, count: int) -> torch.Tensor:
    """[3, count] positions of ``count`` text tokens after a sequence of ``positions`` [3, L]:
    from its largest position + 1 on, alike in the three sections (as ``generate`` and vLLM
    place generated tokens)."""
    first = int(positions.max()) + 1 if positions.numel() else 0
    return torch.arange(first, first + count).expand(3, -1)
