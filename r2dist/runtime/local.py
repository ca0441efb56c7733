"""runtime=local: every worker is a plain object in this process.

A debugger steps through a whole GRPO step. The Ray runtime builds the same
worker classes as actors and hands the controller proxies with the same methods.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from r2dist.config import Config
from r2dist.workers.learner import Learner, LearnerSpec
from r2dist.workers.reward_worker import RewardWorker
from r2dist.workers.rollout_worker import RolloutWorker


class LocalRuntime:
    """Builds workers in-process."""

    def __init__(self, cfg: Config, splits: Mapping[str, str | Path]):
        self.cfg = cfg
        self.splits = dict(splits)

    def rollout(self, model_path: str | Path) -> RolloutWorker:
        return RolloutWorker(self.cfg, model_path, self.splits)

    def reward(self) -> RewardWorker:
        return RewardWorker(self.cfg, self.splits)

    def learner(self, stage: str, policy_path: str | Path, ref_path: str | Path | None = None) -> Learner:
        return Learner(self.cfg, LearnerSpec(stage, policy_path, self.splits, ref_path))

    def shutdown(self) -> None:
        """Nothing to release: the workers die with their references."""
