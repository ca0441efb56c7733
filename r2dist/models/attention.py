"""``sdpa_gqa``: PyTorch SDPA that takes grouped key/value heads itself, for CPU runs.

HF's ``sdpa`` attention copies every key/value head out to the query heads of its
group (``repeat_kv``) whenever a mask is given, which a left-padded batch always
has; at the local model's size that copy of the whole KV cache, made again at
every decoding step, was the largest item of the HF engine's profile. Torch's
SDPA accepts the grouped heads directly (``enable_gqa``, torch >= 2.5) and gives
the same numbers (tests/test_attention.py: bit for bit on CPU, forward and
backward). It is registered with HF's own extension points (``AttentionInterface``
and, so that HF builds the same masks as for ``sdpa``, ``AttentionMaskInterface``)
rather than patched in. On CUDA a masked ``enable_gqa`` call falls back to SDPA's
slow math kernel, so the GPU recipes keep ``sdpa``.
"""

from __future__ import annotations

import torch
from transformers import AttentionInterface
from transformers.masking_utils import AttentionMaskInterface, sdpa_mask

SDPA_GQA = "sdpa_gqa"


def sdpa_gqa_forward(
    module: torch.nn.Module,
    query: torch.Tensor,
    key: torch.Tensor,
    value: torch.Tensor,
    attention_mask: torch.Tensor | None,
    dropout: float = 0.0,
    scaling: float | None = None,
    is_causal: bool | None = None,
    **_: object,
) -> tuple[torch.Tensor, None]:
    """HF's attention-function signature: [batch, heads, q, dim] in, [batch, q, heads, dim] out."""
    causal = is_causal if is_causal is not None else getattr(module, "is_causal", True)
    out = torch.nn.functional.scaled_dot_product_attention(
        query,
        key,
        value,
        attn_mask=attention_mask,
        dropout_p=dropout,
        scale=scaling,
        is_causal=bool(query.shape[2] > 1 and attention_mask is None and causal),
        enable_gqa=key.shape[1] != query.shape[1],
    )
    return out.transpose(1, 2).contiguous(), None


def register_sdpa_gqa() -> None:
    """Make ``attn_implementation="sdpa_gqa"`` loadable (idempotent)."""
    AttentionInterface.register(SDPA_GQA, sdpa_gqa_forward)
    AttentionMaskInterface.register(SDPA_GQA, sdpa_mask)
