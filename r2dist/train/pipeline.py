"""A whole run: data -> base eval -> each stage -> its eval -> summary.json.

Every phase is recorded in ``run_state.json`` when it ends, and training
stages checkpoint as they go, so a run killed anywhere resumes where it was.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from r2dist.config import Config
from r2dist.data.io import load_dataset
from r2dist.tracking.tracker import Tracker
from r2dist.train.checkpoint import (
    RunProgress,
    TrainerState,
    complete_checkpoints,
    read_state,
    write_json_atomic,
)
from r2dist.train.context import RunContext
from r2dist.train.evaluation_phase import evaluate_policy
from r2dist.train.grpo import run_grpo
from r2dist.train.prepare import prepare_data, prepare_model
from r2dist.train.sft import run_sft

RUN_FILES = ("run_state.json", "metrics.jsonl", "summary.json", "wandb_run_id")
RUN_DIRS = ("checkpoints", "models", "eval", "media", "tables", "wandb")


def run(cfg: Config) -> dict:
    out = Path(cfg.output_dir)
    if cfg.resume == "none":
        clear_run(out)
    out.mkdir(parents=True, exist_ok=True)
    splits = prepare_data(cfg)
    init_model = prepare_model(cfg, splits, out)
    resume_state, resume_path = find_resume(cfg, out)
    from r2dist.runtime import make_runtime

    runtime = make_runtime(cfg, splits)
    try:
        with Tracker(cfg, out) as tracker:
            ctx = RunContext(
                cfg, out, runtime, tracker, RunProgress(out),
                load_dataset(splits["train"]), load_dataset(splits["eval"]), step_offsets(cfg),
            )
            run_phases(ctx, init_model, resume_state, resume_path)
    finally:
        runtime.shutdown()
    summary = {"stages": ctx.progress.evals}
    write_json_atomic(out / "summary.json", summary)
    return summary


def run_phases(ctx: RunContext, init_model, resume_state: TrainerState | None, resume_path: Path | None) -> None:
    cfg = ctx.cfg
    if cfg.eval.enabled and not ctx.progress.is_done("eval_base"):
        ctx.progress.record_eval("base", evaluate_policy(ctx, ctx.runtime.rollout(init_model), "base", 0))
    model = init_model
    for stage in cfg.stages:
        if not ctx.progress.is_done(stage):
            from_ckpt = resume_path if resume_state and resume_state.stage == stage else None
            start = resume_state.stage_step if from_ckpt else 0
            if stage == "sft":
                model = run_sft(ctx, model, from_ckpt, start)
            else:
                model = run_grpo(ctx, model, reference_model(ctx, init_model), from_ckpt, start)
            ctx.progress.mark_done(stage)
        model = ctx.model_dir(stage)
        if cfg.eval.enabled and not ctx.progress.is_done(f"eval_{stage}"):
            step = ctx.global_step(stage, stage_steps(cfg, stage))
            ctx.progress.record_eval(stage, evaluate_policy(ctx, ctx.runtime.rollout(model), stage, step))


def reference_model(ctx: RunContext, init_model):
    """GRPO's KL reference: the SFT model when this run trained one, else the start model."""
    return ctx.model_dir("sft") if "sft" in ctx.cfg.stages else init_model


def stage_steps(cfg: Config, stage: str) -> int:
    return cfg.sft.steps if stage == "sft" else cfg.grpo.steps


def step_offsets(cfg: Config) -> dict[str, int]:
    offsets, total = {}, 0
    for stage in cfg.stages:
        offsets[stage] = total
        total += stage_steps(cfg, stage)
    return offsets


def find_resume(cfg: Config, out: Path) -> tuple[TrainerState | None, Path | None]:
    """The checkpoint to continue from: ``auto`` = the newest complete one, or a PATH."""
    if cfg.resume in ("auto", "none"):
        found = complete_checkpoints(out)
        return (read_state(found[-1]), found[-1]) if found else (None, None)
    path = Path(cfg.resume)
    return read_state(path), path


def clear_run(out: Path) -> None:
    """resume=none: forget an earlier run in this output directory (its files only)."""
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
    for name in RUN_DIRS:
        shutil.rmtree(out / name, ignore_errors=True)
