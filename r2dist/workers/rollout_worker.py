"""The rollout worker: G responses per prompt from the current policy weights."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from r2dist.config import Config
from r2dist.models.loading import load_model, load_processor, worker_device
from r2dist.rollout.base import Generation, RolloutEngine, SamplingParams
from r2dist.workers.sample_store import SampleStore


def build_engine(
    cfg: Config, model_path: str | Path, store: SampleStore, device_key: int = 0
) -> RolloutEngine:
    """``device_key``: the placement bundle the worker sits in (handle syncs pick by it)."""
    if cfg.rollout.engine == "vllm":
        # The only import of vLLM: a CPU install never reaches it.
        from r2dist.rollout.vllm_engine import VLLMRolloutEngine

        return VLLMRolloutEngine(cfg, model_path, store.processor, device_key=device_key)
    from r2dist.rollout.hf_engine import HFRolloutEngine

    model = load_model(model_path, cfg.model).to(worker_device())
    return HFRolloutEngine(
        model, store.processor, device_key=device_key, sleep_when_idle=cfg.rollout.sleep_when_idle
    )


@dataclass
class Rollouts:
    """One call's groups (prompt-major) and the seconds the engine spent generating
    them: the controller's measure of how busy the rollout workers were."""

    groups: list[list[Generation]]
    generate_s: float


@dataclass
class Ready:
    """A rollout computed when it was submitted (runtime=local), with the Ray group's
    ``result()``: the controller's schedule does not know which runtime it drives."""

    rollouts: Rollouts

    def result(self) -> Rollouts:
        return self.rollouts


class RolloutWorker:
    """Holds a generation engine and the datasets; receives ids, returns tokens and texts.

    ``weight_version`` counts syncs from the learner, so a controller can check
    that a batch was sampled from the weights it expects.
    """

    def __init__(
        self,
        cfg: Config,
        model_path: str | Path,
        splits: Mapping[str, str | Path],
        device_key: int = 0,
    ):
        processor = load_processor(model_path, cfg.model)
        self.store = SampleStore(splits, cfg.data, processor)
        self.engine = build_engine(cfg, model_path, self.store, device_key)

    @property
    def weight_version(self) -> int:
        return self.engine.weight_version

    def generate(
        self, split: str, ids: Sequence[str], n: int, params: SamplingParams
    ) -> list[list[Generation]]:
        return self.sample(split, ids, n, params).groups

    def sample(self, split: str, ids: Sequence[str], n: int, params: SamplingParams) -> Rollouts:
        start = time.perf_counter()
        groups = self.engine.generate(self.store.encode(split, ids), n, params)
        return Rollouts(groups, time.perf_counter() - start)

    def submit(self, split: str, ids: Sequence[str], n: int, params: SamplingParams) -> Ready:
        """In-process: generated now, in the controller's order."""
        return Ready(self.sample(split, ids, n, params))

    def sleep(self) -> None:
        """The learner phase begins: the engine sleeps (``RolloutEngine.sleep``)."""
        self.engine.sleep()

    def shutdown(self) -> None:
        """The engine's processes stopped (``RolloutEngine.shutdown``)."""
        self.engine.shutdown()

    def load_weights(self, weights: Mapping[str, torch.Tensor], version: int) -> int:
        """In-process sync (runtime=local)."""
        self.engine.load_weights(weights, version)
        return version
