"""The clipped GRPO objective with a KL penalty to the reference (docs/method.md §3)."""

from __future__ import annotations

import torch
from torch import Tensor

from r2dist.algo.advantages import STD_MODES
from r2dist.algo.aggregate import AGG_MODES, aggregate
from r2dist.algo.kl import KL_ESTIMATORS, MAX_LOG_RATIO, kl_penalty
from r2dist.algo.lookup import select
from r2dist.config import AlgorithmConfig


def check_algorithm_config(cfg: AlgorithmConfig) -> None:
    """Fail at recipe load, not at step 1, on a bad name or range."""
    select(STD_MODES, cfg.advantage_std, "algorithm.advantage_std")
    select(KL_ESTIMATORS, cfg.kl_estimator, "algorithm.kl_estimator")
    select(AGG_MODES, cfg.loss_agg, "algorithm.loss_agg")
    if not 0.0 <= cfg.clip_eps_low < 1.0:
        raise ValueError(f"algorithm.clip_eps_low must be in [0, 1), got {cfg.clip_eps_low}")
    if cfg.clip_eps_high < 0.0:
        raise ValueError(f"algorithm.clip_eps_high must be >= 0, got {cfg.clip_eps_high}")
    if cfg.kl_coef < 0.0:
        raise ValueError(f"algorithm.kl_coef must be >= 0, got {cfg.kl_coef}")
    if cfg.max_staleness < 0:
        raise ValueError(f"algorithm.max_staleness must be >= 0, got {cfg.max_staleness}")
    if cfg.behaviour_weight_cap < 0.0:
        raise ValueError(
            f"algorithm.behaviour_weight_cap must be >= 0 (0 = no cap), got {cfg.behaviour_weight_cap}"
        )


def _masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    return (torch.where(mask, x, 0.0).sum() / mask.sum().clamp(min=1)).detach()


def grpo_loss(
    logp: Tensor,
    old_logp: Tensor,
    ref_logp: Tensor | None,
    advantages: Tensor,
    mask: Tensor,
    cfg: AlgorithmConfig,
    norm_length: int = 0,
    global_num_seqs: int | None = None,
    global_num_tokens: int | None = None,
    behaviour_logp: Tensor | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """Loss (scalar) and detached token-mean stats for one (micro-)batch.

    logp / old_logp / ref_logp / mask are [N, L] over response tokens;
    advantages is [N]. old_logp, ref_logp and advantages are treated as
    constants. The KL term is added when cfg.kl_coef > 0; with a reference
    given it is logged (``kl``) even at kl_coef = 0. cfg.kl_clamp (> 0, checked at
    load) bounds each token's KL value. ``norm_length`` is only read by seq-mean-token-sum-norm.

    ``behaviour_logp`` [N, L] (stale rollouts, max_staleness > 0): the decoupled
    objective. ``old_logp`` is then the proximal policy (the learner's weights
    before this update), which the clip is centred on, and each token's clipped
    term is weighted by pi_prox / pi_behaviour, capped at cfg.behaviour_weight_cap
    (docs/method.md §3, "Stale batches").
    """
    if logp.dim() != 2 or not logp.shape == old_logp.shape == mask.shape:
        raise ValueError(
            f"logp {tuple(logp.shape)}, old_logp {tuple(old_logp.shape)} and mask "
            f"{tuple(mask.shape)} must all be the same [N, L]"
        )
    if advantages.shape != logp.shape[:1]:
        raise ValueError(f"advantages {tuple(advantages.shape)} must be [N={logp.shape[0]}]")
    if cfg.kl_coef > 0 and ref_logp is None:
        raise ValueError("algorithm.kl_coef > 0 needs ref_logp")
    valid = mask.bool()
    # Zero the log-ratio at padding first, so garbage there cannot become inf/NaN.
    log_ratio = torch.where(valid, logp - old_logp.detach(), 0.0)
    ratio = log_ratio.clamp(-MAX_LOG_RATIO, MAX_LOG_RATIO).exp()
    adv = advantages.detach().to(logp.dtype).unsqueeze(-1)
    low, high = 1.0 - cfg.clip_eps_low, 1.0 + cfg.clip_eps_high
    pg = -torch.minimum(ratio * adv, ratio.clamp(low, high) * adv)
    stats: dict[str, Tensor] = {}
    if behaviour_logp is not None:
        weight = behaviour_weight(old_logp, behaviour_logp, valid, cfg.behaviour_weight_cap)
        pg = weight * pg
        stats["behaviour_weight"] = _masked_mean(weight, valid)
    # The clip is active where min() picked the clipped term, i.e. no gradient.
    clipped = ((ratio > high) & (adv > 0)) | ((ratio < low) & (adv < 0))

    per_token = pg
    if ref_logp is not None:
        kl = kl_penalty(
            torch.where(valid, logp, 0.0),
            torch.where(valid, ref_logp.detach(), 0.0),
            cfg.kl_estimator,
            cfg.kl_clamp,
        )
        if cfg.kl_coef > 0:
            per_token = pg + cfg.kl_coef * kl
        stats["kl"] = _masked_mean(kl, valid)

    loss = aggregate(
        per_token, valid, cfg.loss_agg, norm_length, global_num_seqs, global_num_tokens
    )
    stats["pg_loss"] = _masked_mean(pg, valid)
    stats["clipfrac"] = _masked_mean(clipped.to(logp.dtype), valid)
    stats["ratio_mean"] = _masked_mean(ratio, valid)
    return loss, stats


def behaviour_weight(old_logp: Tensor, behaviour_logp: Tensor, valid: Tensor, cap: float) -> Tensor:
    """[N, L] pi_prox / pi_behaviour per token (1 at padding), detached; capped when cap > 0."""
    log_w = torch.where(valid, old_logp.detach() - behaviour_logp.detach(), 0.0)
    weight = log_w.clamp(-MAX_LOG_RATIO, MAX_LOG_RATIO).exp()
    return weight.clamp(max=cap) if cap > 0 else weight
