"""Stage 2: the GRPO controller. ``grpo_step`` reads like docs/method.md §3."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from r2dist.algo import group_advantages, group_stats
from r2dist.tracking import keys
from r2dist.tracking.progress import stage_progress
from r2dist.train.checkpoint import TrainerState, save_checkpoint
from r2dist.train.context import RunContext
from r2dist.train.evaluation_phase import evaluate_policy
from r2dist.train.rollout_queue import RolloutQueue, SampledBatch, load_inflight
from r2dist.train.timing import PhaseTimer
from r2dist.workers.learner import GRPOBatch
from r2dist.workers.learner_stats import GRPOStats


def grpo_step(
    ctx: RunContext, workers, step: int, queue: RolloutQueue | None = None
) -> tuple[dict[str, float], list]:
    """One GRPO iteration; returns its metrics and the scored responses.

    ``queue``: the run's rollouts ahead of the learner (``rollout_queue``); None is the
    synchronous step on its own (tools and tests that drive steps one at a time).
    """
    cfg, rollout, reward, learner = ctx.cfg, *workers
    if queue is None:
        queue = RolloutQueue(cfg, ctx.train, rollout, step, step + 1)
    G = cfg.rollout.group_size
    timer = PhaseTimer()
    with timer("step"):
        queue.fill(step)
        with timer("learner_waits_for_rollout"):
            sampled = queue.take(step)
        # The learner phase begins: a colocated engine frees its GPU until the sync below.
        rollout.sleep()
        responses, row_ids = sampled.responses, sampled.row_ids
        with timer("reward"):
            scores = reward.score("train", row_ids, [r.text for r in responses])
        rewards = torch.as_tensor(scores.reward, dtype=torch.float32)
        advantages = group_advantages(rewards, G, cfg.algorithm.advantage_std)
        batch = GRPOBatch("train", row_ids, [r.token_ids for r in responses], behaviour(cfg, sampled))
        with timer("ref"):
            # One update per batch: the learner takes logp_old from its own forward.
            old_logp = learner.logprobs(batch) if cfg.algorithm.num_iterations > 1 else None
            ref_logp = learner.logprobs(batch, reference=True)
        with timer("update"):
            stats = learner.grpo_update(batch, old_logp, ref_logp, advantages)
        with timer("sync"):
            rollout.load_weights(learner.sync_source(), version=step + 1)
    metrics = step_metrics(cfg, stats, scores, rewards, responses, timer, learner.skipped_steps)
    metrics.update(async_metrics(step, sampled, timer, queue.dropped))
    metrics.update(reward.metrics())
    return metrics, list(zip(row_ids, responses, scores.rows(), strict=True))


def behaviour(cfg, sampled: SampledBatch) -> list[list[float]] | None:
    """The engine's log-probs for the decoupled objective; None for a synchronous run,
    whose batch the current weights sampled."""
    if cfg.algorithm.max_staleness == 0:
        return None
    if any(r.logprobs is None for r in sampled.responses):
        raise RuntimeError(
            "algorithm.max_staleness > 0 needs the behaviour log-probs of every sampled "
            f"token, and rollout.engine={cfg.rollout.engine} returned none"
        )
    return [r.logprobs for r in sampled.responses]


def async_metrics(step: int, sampled: SampledBatch, timer: PhaseTimer, dropped: int) -> dict[str, float]:
    """How stale the batch was and who waited for whom (docs/ray.md, "Asynchronous")."""
    t = timer.seconds
    staleness = [step - v for v in sampled.versions]  # one per response
    learner_busy = t["ref"] + t["update"]
    return {
        keys.ASYNC_STALENESS_MEAN: float(np.mean(staleness)),
        keys.ASYNC_STALENESS_MAX: float(max(staleness)),
        keys.ASYNC_DROPPED_BATCHES: float(dropped),
        keys.timing("rollout"): sampled.generate_s,
        keys.timing("rollout_waits_for_learner"): max(t["step"] - sampled.generate_s, 0.0),
        keys.ASYNC_ROLLOUT_IDLE: max(1.0 - sampled.generate_s / t["step"], 0.0),
        keys.ASYNC_LEARNER_IDLE: max(1.0 - learner_busy / t["step"], 0.0),
    }


def step_metrics(cfg, stats: GRPOStats, scores, rewards, responses, timer, skipped) -> dict[str, float]:
    lengths = np.array([len(r.token_ids) for r in responses])
    means = scores.means()
    valid_rate = means.pop("valid_rate")
    out = {
        keys.ACTOR_PG_LOSS: stats.pg_loss,
        keys.ACTOR_KL: stats.kl if stats.kl is not None else 0.0,
        keys.ACTOR_CLIPFRAC: stats.clipfrac,
        keys.ACTOR_ENTROPY: stats.entropy,
        keys.ACTOR_GRAD_NORM: stats.grad_norm,
        keys.ACTOR_LR: stats.lr,
        keys.ACTOR_SKIPPED_NONFINITE: skipped,
        **({keys.ACTOR_BEHAVIOUR_WEIGHT: stats.behaviour_weight} if stats.behaviour_weight is not None else {}),
        **{keys.reward_mean(name): value for name, value in means.items()},
        keys.REWARD_VALID_RATE: valid_rate,
        **group_stats(rewards, cfg.rollout.group_size),
        keys.RESPONSE_LENGTH_MEAN: float(lengths.mean()),
        keys.RESPONSE_LENGTH_MAX: float(lengths.max()),
        keys.RESPONSE_LENGTH_CLIP_RATIO: float(np.mean([not r.finished for r in responses])),
        **timer.as_metrics(),
        **stats.memory_gb,  # device memory, GPU only
    }
    out[keys.PERF_TOKENS_PER_S] = float(lengths.sum()) / timer.seconds["step"]
    return out


def run_grpo(
    ctx: RunContext, policy_path: Path | str, ref_path: Path | str, resume_from: Path | None, start_step: int
) -> Path:
    """Train ``cfg.grpo.steps`` steps; the rollout workers are re-synced after each update
    and sample up to ``algorithm.max_staleness`` steps ahead (``rollout_queue``)."""
    cfg = ctx.cfg
    start = resume_from or policy_path
    learner = ctx.runtime.learner("grpo", start, ref_path)
    if resume_from is not None:
        learner.load_state(resume_from)
    workers = (ctx.runtime.rollout(start), ctx.runtime.reward(), learner)
    queue = RolloutQueue(cfg, ctx.train, workers[0], start_step, cfg.grpo.steps, load_inflight(resume_from))
    with stage_progress("grpo", cfg.grpo.steps, start_step, cfg.logging.progress) as bar:
        for step in range(start_step, cfg.grpo.steps):
            metrics, scored = grpo_step(ctx, workers, step, queue)
            global_step = ctx.global_step("grpo", step + 1)
            if (step + 1) % cfg.logging.log_every == 0:
                ctx.tracker.log(metrics, global_step)
            if cfg.grpo.log_samples_every and (step + 1) % cfg.grpo.log_samples_every == 0:
                log_samples_table(ctx, scored, global_step)
            bar.update(1, reward=metrics[keys.reward_mean("total")], loss=metrics[keys.ACTOR_PG_LOSS])
            if cfg.eval.every_n_steps and (step + 1) % cfg.eval.every_n_steps == 0 and step + 1 < cfg.grpo.steps:
                evaluate_policy(ctx, workers[0], "grpo", global_step, write=False)
            if (step + 1) % cfg.checkpoint.every_n_steps == 0 or step + 1 == cfg.grpo.steps:
                state = TrainerState("grpo", step + 1, global_step)
                save_checkpoint(ctx.output_dir, cfg.checkpoint.keep_last, learner, state, queue.save)
    out = ctx.model_dir("grpo")
    learner.export(out)
    return out


def log_samples_table(ctx: RunContext, scored: list, step: int, limit: int = 16) -> None:
    names = [k for k in scored[0][2] if k != "valid"] if scored else []  # scores, then terms
    columns = ["id", "response", *names]
    rows = [[sid, g.text, *(row[c] for c in names)] for sid, g, row in scored[:limit]]
    ctx.tracker.log_table(keys.SAMPLES_TABLE, columns, rows, step)
