"""Per-token loss [N, L] -> scalar, in the ways GRPO variants normalise it.

Gradient accumulation: a learner that splits a batch into micro-batches passes
the whole batch's counts (``count_normalizers`` on the full mask, or summed over
the micro-batch masks) as ``global_num_seqs`` / ``global_num_tokens``; the
per-micro-batch losses then sum to exactly the full-batch loss. A response with
no valid tokens (padding) contributes 0 and is not counted as a response.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from r2dist.algo.lookup import select

# (masked per-token [N, L], bool mask [N, L], norm_length, num_seqs, num_tokens)
AggMode = Callable[[Tensor, Tensor, int, int | None, int | None], Tensor]


def count_normalizers(mask: Tensor) -> tuple[int, int]:
    """(responses with >= 1 valid token, valid tokens) of a mask [N, L]."""
    tokens = mask.bool().sum(-1)
    return int((tokens > 0).sum()), int(tokens.sum())


def _num_seqs(mask: Tensor, given: int | None) -> Tensor | int:
    if given is not None:
        return max(given, 1)
    return (mask.sum(-1) > 0).sum().clamp(min=1)


def _seq_mean_token_mean(
    x: Tensor, mask: Tensor, norm_length: int, num_seqs: int | None, num_tokens: int | None
) -> Tensor:
    # The paper's 1/G sum_i 1/|o_i| sum_t, averaged over prompts too.
    per_seq = x.sum(-1) / mask.sum(-1).clamp(min=1)
    return per_seq.sum() / _num_seqs(mask, num_seqs)


def _token_mean(
    x: Tensor, mask: Tensor, norm_length: int, num_seqs: int | None, num_tokens: int | None
) -> Tensor:
    # DAPO: every valid token of the batch weighs the same.
    denom = max(num_tokens, 1) if num_tokens is not None else mask.sum().clamp(min=1)
    return x.sum() / denom


def _seq_mean_token_sum_norm(
    x: Tensor, mask: Tensor, norm_length: int, num_seqs: int | None, num_tokens: int | None
) -> Tensor:
    # Dr. GRPO: a fixed length instead of |o_i|, so long answers are not down-weighted.
    if norm_length <= 0:
        raise ValueError(f"seq-mean-token-sum-norm needs norm_length > 0, got {norm_length}")
    return x.sum() / norm_length / _num_seqs(mask, num_seqs)


AGG_MODES: dict[str, AggMode] = {
    "seq-mean-token-mean": _seq_mean_token_mean,
    "token-mean": _token_mean,
    "seq-mean-token-sum-norm": _seq_mean_token_sum_norm,
}


def aggregate(
    per_token: Tensor,
    mask: Tensor,
    mode: str,
    norm_length: int = 0,
    global_num_seqs: int | None = None,
    global_num_tokens: int | None = None,
) -> Tensor:
    """Reduce a per-token loss [N, L] over the valid tokens of ``mask`` (bool or 0/1).

    Masked positions are replaced by 0 before any sum, so NaN or inf there
    (e.g. log-probs of padding) cannot reach the loss.
    """
    fn = select(AGG_MODES, mode, "loss aggregation mode")
    if per_token.dim() != 2 or per_token.shape != mask.shape:
        raise ValueError(
            f"per_token {tuple(per_token.shape)} and mask {tuple(mask.shape)} must both be [N, L]"
        )
    valid = mask.bool()
    x = torch.where(valid, per_token, 0.0)
    return fn(x, valid, norm_length, global_num_seqs, global_num_tokens)
