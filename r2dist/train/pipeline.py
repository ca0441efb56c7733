"""A whole run: data -> base eval -> each stage -> its eval -> summary.json.

Every phase is recorded in ``run_state.json`` when it ends, and training
stages checkpoint as they go, so a run killed anywhere resumes where it was.
The run holds its output directory's lock throughout (``run_dir``); where it
starts is decided from files before any work (``start``).
"""

from __future__ import annotations

import contextlib
import functools
import pickle
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from r2dist.config import Config
from r2dist.data.io import load_dataset
from r2dist.recipes import config_to_dict, save_config
from r2dist.tracking.tracker import Tracker
from r2dist.train.checkpoint import RunProgress, drop_after, write_json_atomic
from r2dist.train.context import RunContext
from r2dist.train.errors import RunError
from r2dist.train.evaluation_phase import evaluate_policy
from r2dist.train.grpo import run_grpo
from r2dist.train.prepare import prepare_data, prepare_model
from r2dist.train.run_dir import RunFiles, RunLock
from r2dist.train.sft import run_sft
from r2dist.train.start import Start, phases, plan, stage_steps

ModelSource = Callable[[], "Path | str"]


def run(cfg: Config) -> dict:
    out = Path(cfg.output_dir)
    with RunLock(out):
        # Checks first: a bad resume= or dataset stops the run before it deletes or writes.
        start = plan(cfg, out)
        splits = prepare_data(cfg)
        train, held_out = load_dataset(splits["train"]), load_dataset(splits["eval"])
        files = RunFiles(out)
        if cfg.resume == "none":
            files.clear()
        files.claim()
        progress = begin(cfg, out, start)
        save_config(cfg, out / "config.yaml")
        init_model = functools.cache(lambda: prepare_model(cfg, splits, out))
        from r2dist.runtime import make_runtime

        runtime = make_runtime(cfg, splits)
        try:
            tracked = Tracker(cfg.logging, out, config_to_dict(cfg), keep_through=start.resume_step)
            with tracked as tracker:
                ctx = RunContext(cfg, out, runtime, tracker, progress, train, held_out, start.steps)
                run_phases(ctx, start, init_model)
        finally:
            runtime.shutdown()
        summary = {"stages": ctx.progress.evals}
        write_json_atomic(out / "summary.json", summary)
    return summary


def begin(cfg: Config, out: Path, start: Start) -> RunProgress:
    """Record in ``run_state.json`` (and the checkpoints) where this run starts."""
    progress = RunProgress(out)
    if start.redo:
        progress.forget(start.redo)
        drop_after(out, start.resume_step)
    if start.origin:
        progress.start_from(start.checkpoint, start.reference, start.skip)
    if all(progress.is_done(p) for p in phases(cfg) if _enabled(cfg, p)):
        print(
            f"note: every phase of the run in {out} is done; resume=none starts it afresh, "
            "resume=PATH goes back to one of its checkpoints",
            file=sys.stderr,
        )
    return progress


def _enabled(cfg: Config, phase: str) -> bool:
    if phase == "eval_base":
        return cfg.eval.enabled and cfg.eval.base
    return cfg.eval.enabled or not phase.startswith("eval_")


def run_phases(ctx: RunContext, start: Start, init_model: ModelSource) -> None:
    cfg = ctx.cfg
    if _enabled(cfg, "eval_base") and not ctx.progress.is_done("eval_base"):
        ctx.progress.record_eval("base", evaluate_policy(ctx, ctx.runtime.rollout(init_model()), "base", 0))
    previous: Path | None = None  # the last stage's export: the next stage starts there
    for stage in cfg.stages:
        if not ctx.progress.is_done(stage):
            from_ckpt = start.checkpoint if start.state and start.state.stage == stage else None
            step = start.state.stage_step if from_ckpt else 0
            policy = from_ckpt or previous or init_model()
            with _refusing_pickles(from_ckpt):
                if stage == "sft":
                    run_sft(ctx, policy, from_ckpt, step)
                else:
                    run_grpo(ctx, policy, reference_model(ctx, start, init_model), from_ckpt, step)
            ctx.progress.mark_done(stage)
        previous = ctx.model_dir(stage)
        if cfg.eval.enabled and not ctx.progress.is_done(f"eval_{stage}"):
            step = ctx.global_step(stage, stage_steps(cfg, stage))
            ctx.progress.record_eval(stage, evaluate_policy(ctx, ctx.runtime.rollout(previous), stage, step))


def reference_model(ctx: RunContext, start: Start, init_model: ModelSource) -> Path | str:
    """GRPO's KL reference: the one of the run a checkpoint came from, else the SFT model
    when this run trains one, else the start model."""
    if start.reference:
        return start.reference
    return ctx.model_dir("sft") if "sft" in ctx.cfg.stages else init_model()


@contextlib.contextmanager
def _refusing_pickles(checkpoint: Path | None) -> Iterator[None]:
    """Turn torch's refusal to unpickle code from a checkpoint into one line."""
    try:
        yield
    except pickle.UnpicklingError as exc:
        advice = ("Weights only load failed", "Please file an issue", "Check the documentation")
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        why = next((line for line in lines if not line.startswith(advice)), "not plain tensors")
        why = why.split(". ")[0].rstrip(".")  # torch's own words, without its advice to unpickle
        raise RunError(
            f"checkpoint {checkpoint}: its optimizer state holds more than tensors ({why}); "
            "r2dist loads saved state with weights_only=True and runs no code from a file"
        ) from None
