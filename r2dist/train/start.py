"""Where a run starts, decided from files only, before any work.

``resume=none`` starts from the start model (``run_dir`` deletes the old run first).
``resume=auto`` continues this output directory's newest complete checkpoint
(or, for a run that began from another run's checkpoint and has none of its own
yet, that one). ``resume=PATH`` continues the stage and step of the checkpoint
at PATH: from this directory's own run it goes back there (later phases and
checkpoints are redone); from another run it needs a fresh output directory,
skips the phases before the checkpoint and keeps the KL reference that run
used; given again to a directory whose run began from that checkpoint, it
continues that run as ``resume=auto`` does. Whatever cannot be honoured stops
the run with one line saying what is missing.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from r2dist.config import Config
from r2dist.train.checkpoint import RunProgress, TrainerState, complete_checkpoints, read_state
from r2dist.train.errors import RunError


@dataclass(frozen=True)
class Start:
    """A run's starting point."""

    checkpoint: Path | None = None  # continue from here, or from the start model
    state: TrainerState | None = None
    reference: str | None = None  # GRPO's KL reference when another run's (else this run's)
    skip: tuple[str, ...] = ()  # phases before another run's checkpoint: done there
    redo: tuple[str, ...] = ()  # phases of this run after its checkpoint: done again
    origin: bool = False  # the checkpoint is another run's (record it for later resumes)
    steps: dict[str, int] = field(default_factory=dict)  # logging step of each stage's step 0

    @property
    def resume_step(self) -> int:
        """The last logging step whose records stay valid."""
        return self.state.global_step if self.state else 0


def phases(cfg: Config) -> list[str]:
    """Every phase of a run, in order."""
    return ["eval_base", *(p for stage in cfg.stages for p in (stage, f"eval_{stage}"))]


def stage_steps(cfg: Config, stage: str) -> int:
    return cfg.sft.steps if stage == "sft" else cfg.grpo.steps


def step_offsets(cfg: Config, anchor: TrainerState | None) -> dict[str, int]:
    """Stages log on one axis; a checkpoint fixes its own stage's offset (it may come from
    a run with other step counts)."""
    offsets, total = {}, 0
    for stage in cfg.stages:
        if anchor is not None and anchor.stage == stage:
            total = anchor.global_step - anchor.stage_step
        offsets[stage] = total
        total += stage_steps(cfg, stage)
    return offsets


def plan(cfg: Config, out: Path) -> Start:
    """The start of ``cfg``'s run in output directory ``out`` (RunError if it has none)."""
    if cfg.resume == "none":  # what is in out is deleted before the run starts
        return _fresh(cfg)
    progress = RunProgress(out)
    if cfg.resume == "auto":
        return _continue(cfg, out, progress)
    return _from_path(cfg, out, progress, Path(cfg.resume))


def _fresh(cfg: Config) -> Start:
    _check_start_model(cfg)
    return Start(steps=step_offsets(cfg, None))


def _continue(cfg: Config, out: Path, progress: RunProgress) -> Start:
    found = complete_checkpoints(out)
    origin = progress.origin or {}
    reference = origin.get("reference")
    if found:
        state = read_state(found[-1])
        return Start(found[-1], state, reference, steps=step_offsets(cfg, state))
    if origin:
        path = Path(str(origin["checkpoint"]))
        state = _read(path)
        return Start(path, state, reference, steps=step_offsets(cfg, state))
    return _fresh(cfg)


def _from_path(cfg: Config, out: Path, progress: RunProgress, path: Path) -> Start:
    state = _read(path)
    if state.stage not in cfg.stages:
        raise RunError(
            f"resume={path}: a checkpoint of stage '{state.stage}', which stages={cfg.stages} "
            "does not train"
        )
    run = path.parent.parent
    order = phases(cfg)
    first = order.index(state.stage)
    steps = step_offsets(cfg, state)
    if _same_dir(run, out):
        reference = (progress.origin or {}).get("reference")
        return Start(path, state, reference, redo=tuple(order[first:]), steps=steps)
    if _began_from(progress, path):
        return _continue(cfg, out, progress)  # this run was started so and was interrupted
    if progress.state["done"]:
        raise RunError(
            f"resume={path}: output_dir {out} already holds a run; continuing another run's "
            "checkpoint needs a fresh output_dir"
        )
    reference = (
        run_reference(run, path) if state.stage == "grpo" and cfg.algorithm.kl_coef > 0 else None
    )
    return Start(path, state, reference, skip=tuple(order[:first]), origin=True, steps=steps)


def _began_from(progress: RunProgress, path: Path) -> bool:
    """Whether the run in this directory began from the checkpoint at ``path``: then the
    same ``resume=PATH`` again (a sweep trial started anew) continues it, as auto does."""
    origin = progress.origin
    return bool(origin) and _same_dir(Path(str(origin["checkpoint"])), path)


def _read(path: Path) -> TrainerState:
    try:
        return read_state(path)
    except (FileNotFoundError, NotADirectoryError, ValueError, TypeError) as exc:
        raise RunError(f"resume={path}: {exc}") from None


def _same_dir(a: Path, b: Path) -> bool:
    return a.resolve() == b.resolve()


def run_reference(run: Path, checkpoint: Path) -> str:
    """The KL reference the run in directory ``run`` used for its GRPO stage."""
    origin = RunProgress(run).origin  # that run began from yet another run's checkpoint
    if origin and origin.get("reference"):
        reference = str(origin["reference"])
    else:
        config = run / "config.yaml"
        if not config.is_file():
            raise RunError(
                f"resume={checkpoint}: cannot tell which KL reference its run used: no "
                f"{config} (keep checkpoints/step_N inside the run directory that wrote it)"
            )
        saved = yaml.safe_load(config.read_text())
        name = saved["model"]["name_or_path"]
        if "sft" in saved["stages"]:
            reference = str(run / "models" / "sft")
        else:
            reference = str(run / "models" / "init") if name == "tiny" else name
    if os.path.isabs(reference) and not Path(reference).is_dir():
        raise RunError(
            f"resume={checkpoint}: its run's KL reference {reference} is missing; GRPO cannot "
            "continue against another reference"
        )
    return reference


def _check_start_model(cfg: Config) -> None:
    """A local start model (absolute after ``recipes.absolute_paths``) must be there."""
    name = cfg.model.name_or_path
    if os.path.isabs(name) and not Path(name).exists():
        role = (
            "the start model and GRPO's KL reference"
            if cfg.stages == ["grpo"]
            else "the start model"
        )
        raise RunError(
            f"model.name_or_path {name} does not exist ({role}); train it first or point "
            "model.name_or_path at a model directory or hub id"
        )
