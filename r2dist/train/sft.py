"""Stage 1: supervised fine-tuning on the four-step CoT responses."""

from __future__ import annotations

import time
from pathlib import Path

from r2dist.tracking import keys
from r2dist.tracking.progress import stage_progress
from r2dist.train.checkpoint import TrainerState, save_checkpoint
from r2dist.train.context import RunContext
from r2dist.train.data_order import step_ids
from r2dist.train.evaluation_phase import evaluate_policy


def run_sft(ctx: RunContext, policy_path: Path | str, resume_from: Path | None, start_step: int) -> Path:
    """Train ``cfg.sft.steps`` steps from ``policy_path`` (or a checkpoint); export the model."""
    cfg = ctx.cfg
    learner = ctx.runtime.learner("sft", resume_from or policy_path)
    if resume_from is not None:
        learner.load_state(resume_from)
    ids = [s.id for s in ctx.train.samples]
    with stage_progress("sft", cfg.sft.steps, start_step, cfg.logging.progress) as bar:
        for step in range(start_step, cfg.sft.steps):
            started = time.perf_counter()
            stats = learner.sft_step("train", step_ids(ids, cfg.sft.batch_size, cfg.seed, "sft", step))
            elapsed = time.perf_counter() - started
            metrics = {
                keys.SFT_LOSS: stats.loss,
                keys.SFT_GRAD_NORM: stats.grad_norm,
                keys.SFT_LR: stats.lr,
                keys.ACTOR_SKIPPED_NONFINITE: learner.skipped_steps,
                keys.timing("step"): elapsed,
                keys.PERF_TOKENS_PER_S: stats.tokens / elapsed,
                **stats.memory_gb,  # GPU memory
            }
            global_step = ctx.global_step("sft", step + 1)
            if (step + 1) % cfg.logging.log_every == 0:
                ctx.tracker.log(metrics, global_step)
            bar.update(1, loss=metrics[keys.SFT_LOSS], lr=stats.lr)
            if cfg.eval.every_n_steps and (step + 1) % cfg.eval.every_n_steps == 0 and step + 1 < cfg.sft.steps:
                evaluate_midway(ctx, learner, global_step)
            if (step + 1) % cfg.checkpoint.every_n_steps == 0 or step + 1 == cfg.sft.steps:
                state = TrainerState("sft", step + 1, global_step)
                save_checkpoint(ctx.output_dir, cfg.checkpoint.keep_last, learner, state)
    out = ctx.model_dir("sft")
    learner.export(out)
    return out


def evaluate_midway(ctx: RunContext, learner, global_step: int) -> None:
    """Held-out metrics of the weights being trained (``eval.every_n_steps``), logged at
    ``global_step``: so a reader can see whether SFT has converged.

    SFT has no rollout engine to sync, so the weights are exported into one reused
    directory and evaluated from there, the path the stage's final evaluation takes
    under either runtime and engine.
    """
    out = ctx.output_dir / "models" / "sft_midway"
    learner.export(out)
    rollout = ctx.runtime.rollout(out)
    try:
        evaluate_policy(ctx, rollout, "sft", global_step, write=False)
    finally:
        rollout.shutdown()
