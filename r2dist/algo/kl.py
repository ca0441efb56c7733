"""Per-token KL estimators between the policy and the frozen reference (docs/method.md §3).

Clamping, by design: the log-ratio fed to ``exp`` is always clamped to
±MAX_LOG_RATIO (so values and gradients stay finite in float32/bfloat16 for any
input), and ``clamp`` then bounds the per-token *value* to [-clamp, clamp], the
way the authors' released script clamps k3 to ±10. Tokens beyond the value
clamp get no KL gradient, as in that script.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from r2dist.algo.lookup import select

# exp(20) ~ 4.9e8: finite in every float dtype the learner uses except float16.
MAX_LOG_RATIO = 20.0

KLEstimator = Callable[[Tensor, Tensor], Tensor]


def _k1(logp: Tensor, ref_logp: Tensor) -> Tensor:
    return logp - ref_logp


def _k2(logp: Tensor, ref_logp: Tensor) -> Tensor:
    return 0.5 * (logp - ref_logp).square()


def _k3(logp: Tensor, ref_logp: Tensor) -> Tensor:
    d = (ref_logp - logp).clamp(-MAX_LOG_RATIO, MAX_LOG_RATIO)
    # expm1(d) - d rather than exp(d) - d - 1: rounding can then never make it
    # negative (rounded expm1(d) >= d because expm1(d) >= d and d is a float).
    return torch.expm1(d) - d


KL_ESTIMATORS: dict[str, KLEstimator] = {"k1": _k1, "k2": _k2, "k3": _k3}


def kl_penalty(
    logp: Tensor, ref_logp: Tensor, estimator: str = "k3", clamp: float | None = None
) -> Tensor:
    """Per-token KL estimate, same shape as ``logp``.

    k3: d = ref_logp - logp, kl = exp(d) - d - 1 (>= 0, unbiased, low variance);
    k1: logp - ref_logp; k2: (logp - ref_logp)^2 / 2. ``clamp`` (> 0, or None
    for none) bounds the result to [-clamp, clamp].
    """
    fn = select(KL_ESTIMATORS, estimator, "KL estimator")
    if logp.shape != ref_logp.shape:
        raise ValueError(f"logp {tuple(logp.shape)} and ref_logp {tuple(ref_logp.shape)} differ")
    kl = fn(logp, ref_logp)
    if clamp is not None:
        if clamp <= 0:
            raise ValueError(f"kl clamp must be > 0 or None, got {clamp}")
        kl = kl.clamp(-clamp, clamp)
    return kl
