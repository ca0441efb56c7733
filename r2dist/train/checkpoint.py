"""Checkpoints under OUTPUT_DIR/checkpoints/step_N and the run's progress file.

A checkpoint directory holds the HF model (``from_pretrained`` reloads it),
the optimizer and scheduler state, and ``trainer_state.json`` (stage, step).
It counts only once ``COMPLETE`` is written, last, after every file and
directory of it is on disk (fsync): a run killed mid-save resumes from the
previous one, and a directory saved into again loses its old ``COMPLETE``
first. Only names ``step_<int>`` count as checkpoints. Data order and sampling
seeds are functions of the step (``data_order``), so no RNG state needs saving.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

from r2dist.durable import fsync_dir, fsync_tree, write_atomic

COMPLETE = "COMPLETE"
STATE_FILE = "trainer_state.json"
_STEP_NAME = re.compile(r"step_(0|[1-9][0-9]*)")


@dataclass(frozen=True)
class TrainerState:
    stage: str  # sft | grpo
    stage_step: int  # optimizer steps done in this stage
    global_step: int  # steps done over all stages (the logging step)


def step_of(path: Path) -> int | None:
    """The step of a directory named ``step_<int>`` (no sign, no leading zeros), else None."""
    match = _STEP_NAME.fullmatch(path.name)
    return int(match.group(1)) if match else None


def checkpoint_dir(output_dir: Path, global_step: int) -> Path:
    """The empty directory the checkpoint of ``global_step`` is saved into.

    One already there (from an attempt before a resume) first loses ``COMPLETE``,
    durably, then the rest: a kill during the new save never leaves old and new
    files marked complete.
    """
    path = output_dir / "checkpoints" / f"step_{global_step}"
    if path.is_dir() and not path.is_symlink():
        (path / COMPLETE).unlink(missing_ok=True)
        fsync_dir(path)
        shutil.rmtree(path)
    path.mkdir(parents=True)
    fsync_dir(path.parent)
    return path


class Saves(Protocol):
    """A learner (in process or a Ray group): writes its model and optimizer state."""

    def save(self, path: Path) -> None: ...


def save_checkpoint(
    output_dir: Path,
    keep_last: int,
    learner: Saves,
    state: TrainerState,
    save_more: Callable[[Path], None] | None = None,
) -> Path:
    """One stage's checkpoint, SFT's or GRPO's, marked complete, the old ones pruned;
    ``save_more(path)`` writes what else the stage resumes from (GRPO's batches in flight)."""
    path = checkpoint_dir(output_dir, state.global_step)
    learner.save(path)
    if save_more is not None:
        save_more(path)
    mark_complete(path, state)
    prune(output_dir, keep_last)
    return path


def mark_complete(path: Path, state: TrainerState) -> None:
    """Make every file the learner wrote durable, then the state, then ``COMPLETE``."""
    fsync_tree(path)
    write_json_atomic(path / STATE_FILE, asdict(state))
    write_atomic(path / COMPLETE, "ok\n")
    fsync_dir(path.parent)


def read_state(path: Path) -> TrainerState:
    if step_of(path) is None or not (path / COMPLETE).is_file():
        raise FileNotFoundError(
            f"{path} is not a complete checkpoint (a step_<N> directory with a {COMPLETE} file)"
        )
    return TrainerState(**json.loads((path / STATE_FILE).read_text()))


def complete_checkpoints(output_dir: Path) -> list[Path]:
    """Complete checkpoints, oldest first."""
    return sorted(
        (p for p in _step_dirs(output_dir) if (p / COMPLETE).is_file()), key=step_of
    )


def _step_dirs(output_dir: Path) -> list[Path]:
    root = output_dir / "checkpoints"
    if not root.is_dir():
        return []
    return [p for p in root.iterdir() if step_of(p) is not None and p.is_dir()]


def prune(output_dir: Path, keep_last: int) -> None:
    """Delete all but the newest ``keep_last`` complete checkpoints, and stale partial ones."""
    complete = complete_checkpoints(output_dir)
    newest = step_of(complete[-1]) if complete else -1
    for p in complete[: max(0, len(complete) - keep_last)]:
        shutil.rmtree(p, ignore_errors=True)
    for p in _step_dirs(output_dir):
        if not (p / COMPLETE).exists() and step_of(p) < newest:
            shutil.rmtree(p, ignore_errors=True)


def drop_after(output_dir: Path, global_step: int) -> None:
    """Delete the checkpoints newer than ``global_step`` (``COMPLETE`` first): a run sent
    back to an older checkpoint of its own must not resume from its abandoned future."""
    for p in _step_dirs(output_dir):
        if step_of(p) > global_step:
            (p / COMPLETE).unlink(missing_ok=True)
            fsync_dir(p)
            shutil.rmtree(p)


def write_json_atomic(path: Path, obj: Any) -> None:
    write_atomic(path, json.dumps(obj, indent=2, sort_keys=True))


class RunProgress:
    """``run_state.json``: which phases are done, the evaluation of each stage, and, for a
    run started from another run's checkpoint (``resume=PATH``), that checkpoint and its
    KL reference (``origin``), so that a later ``resume=auto`` continues the same way."""

    def __init__(self, output_dir: Path):
        self.path = output_dir / "run_state.json"
        self.state: dict[str, Any] = (
            json.loads(self.path.read_text()) if self.path.exists() else {"done": [], "evals": {}}
        )

    def is_done(self, phase: str) -> bool:
        return phase in self.state["done"]

    def mark_done(self, phase: str) -> None:
        if phase not in self.state["done"]:
            self.state["done"].append(phase)
        write_json_atomic(self.path, self.state)

    def record_eval(self, stage: str, metrics: dict[str, Any]) -> None:
        self.state["evals"][stage] = metrics
        self.mark_done(f"eval_{stage}")

    def forget(self, phases: Sequence[str]) -> None:
        """Undo ``phases`` (and their evaluations): a resume to an earlier checkpoint redoes them."""
        self.state["done"] = [p for p in self.state["done"] if p not in phases]
        for phase in phases:
            if phase.startswith("eval_"):
                self.state["evals"].pop(phase.removeprefix("eval_"), None)
        write_json_atomic(self.path, self.state)

    def start_from(self, checkpoint: Path, reference: str | None, skipped: Sequence[str]) -> None:
        """Record a start from another run's ``checkpoint``: ``skipped`` phases (before it)
        count as done, and the GRPO stage uses that run's KL ``reference``."""
        self.state["origin"] = {"checkpoint": str(checkpoint), "reference": reference}
        self.state["done"] = list(dict.fromkeys([*self.state["done"], *skipped]))
        write_json_atomic(self.path, self.state)

    @property
    def origin(self) -> dict[str, str | None] | None:
        return self.state.get("origin")

    @property
    def evals(self) -> dict[str, Any]:
        return self.state["evals"]
