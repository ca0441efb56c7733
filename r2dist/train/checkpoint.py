"""Checkpoints under OUTPUT_DIR/checkpoints/step_N and the run's progress file.

A checkpoint directory holds the HF model (``from_pretrained`` reloads it),
the optimizer and scheduler state, and ``trainer_state.json`` (stage, step).
It counts only once ``COMPLETE`` is written, last: a run killed mid-save
resumes from the previous one. Data order and sampling seeds are functions of
the step (``data_order``), so no RNG state needs saving.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

COMPLETE = "COMPLETE"
STATE_FILE = "trainer_state.json"


@dataclass(frozen=True)
class TrainerState:
    stage: str  # sft | grpo
    stage_step: int  # optimizer steps done in this stage
    global_step: int  # steps done over all stages (the logging step)


def checkpoint_dir(output_dir: Path, global_step: int) -> Path:
    return output_dir / "checkpoints" / f"step_{global_step}"


def mark_complete(path: Path, state: TrainerState) -> None:
    write_json_atomic(path / STATE_FILE, asdict(state))
    (path / COMPLETE).write_text("ok\n")


def read_state(path: Path) -> TrainerState:
    if not (path / COMPLETE).exists():
        raise FileNotFoundError(f"{path} is not a complete checkpoint (no {COMPLETE} file)")
    return TrainerState(**json.loads((path / STATE_FILE).read_text()))


def complete_checkpoints(output_dir: Path) -> list[Path]:
    """Complete checkpoints, oldest first."""
    root = output_dir / "checkpoints"
    if not root.is_dir():
        return []
    found = [p for p in root.glob("step_*") if (p / COMPLETE).exists()]
    return sorted(found, key=lambda p: int(p.name.split("_")[1]))


def prune(output_dir: Path, keep_last: int) -> None:
    """Delete all but the newest ``keep_last`` complete checkpoints, and stale partial ones."""
    complete = complete_checkpoints(output_dir)
    newest = int(complete[-1].name.split("_")[1]) if complete else -1
    for p in complete[: max(0, len(complete) - keep_last)]:
        shutil.rmtree(p, ignore_errors=True)
    for p in (output_dir / "checkpoints").glob("step_*"):
        if not (p / COMPLETE).exists() and int(p.name.split("_")[1]) < newest:
            shutil.rmtree(p, ignore_errors=True)


def write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True))
    os.replace(tmp, path)


class RunProgress:
    """``run_state.json``: which phases are done and the evaluation of each stage."""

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

    @property
    def evals(self) -> dict[str, Any]:
        return self.state["evals"]
