"""What every stage of a run shares."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from r2dist.config import Config
from r2dist.data.io import Dataset
from r2dist.tracking.tracker import Tracker
from r2dist.train.checkpoint import RunProgress


@dataclass
class RunContext:
    cfg: Config
    output_dir: Path
    runtime: object  # LocalRuntime | RayRuntime: same methods
    tracker: Tracker
    progress: RunProgress
    train: Dataset
    eval: Dataset
    step_offset: dict[str, int]  # logging step of a stage's step 0: stages log on one axis

    def global_step(self, stage: str, stage_step: int) -> int:
        return self.step_offset[stage] + stage_step

    def model_dir(self, stage: str) -> Path:
        """Where a finished stage's HF model is exported."""
        return self.output_dir / "models" / stage
