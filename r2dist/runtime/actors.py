"""The Ray actor classes: the local worker classes plus what distribution needs.

Each wraps one worker of ``r2dist.workers`` and adds only process set-up
(torch.distributed for the learner ranks) and the weight-sync endpoints; the
math stays in the workers. The group modules beside this one turn these into
actors (``ray.remote(cls).options(...)``) and hide them behind proxies.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch

from r2dist.config import Config
from r2dist.rollout.base import Generation, SamplingParams
from r2dist.runtime.buckets import BucketSpec
from r2dist.runtime.weight_sync import (
    Inbox,
    Staging,
    SyncGroup,
    free_endpoint,
    pull_weights,
    push_weights,
    sync_plan,
)


class StaleWeightsError(RuntimeError):
    """A rollout worker asked to generate with weights other than the controller's version."""


def sync_backend() -> str:
    return "nccl" if torch.cuda.is_available() else "gloo"


class RolloutActor:
    """A RolloutWorker that receives its weights from the sync group."""

    def __init__(self, cfg: Config, model_path: str | Path, splits: Mapping[str, str | Path]):
        from r2dist.workers.rollout_worker import RolloutWorker

        self.worker = RolloutWorker(cfg, model_path, splits)
        self.group: SyncGroup | None = None
        self.inbox = Inbox()  # receive buffers, reused by every sync
        self.partial = False  # an engine load failed half-way: its weights are mixed

    def ping(self) -> int:
        """The weight version held (0 = as loaded from the model path)."""
        return self.worker.weight_version

    def generate(
        self, split: str, ids: Sequence[str], n: int, params: SamplingParams, version: int
    ) -> list[list[Generation]]:
        if self.partial or self.worker.weight_version != version:
            state = "partial" if self.partial else f"version {self.worker.weight_version}"
            raise StaleWeightsError(
                f"rollout worker holds {state} weights; the controller expects version {version}"
            )
        return self.worker.generate(split, ids, n, params)

    def load_weights(self, weights: Mapping[str, torch.Tensor], version: int) -> int:
        self.partial = True
        self.worker.load_weights(weights, version)
        self.partial = False
        return version

    def join_sync(self, host: str, port: int, rank: int, size: int, timeout_s: float) -> None:
        """Join as rank ``rank`` (a vLLM engine: ranks ``rank`` to ``rank + TP - 1``, one a GPU worker)."""
        engine = self.worker.engine
        if hasattr(engine, "init_weight_group"):
            engine.init_weight_group(host, port, rank, size, timeout_s)
            return
        self.group = None  # leave the previous group before joining the next
        self.group = SyncGroup(host, port, rank, size, sync_backend(), timeout_s)

    def pull_weights(self, plan: list, version: int) -> int:
        """Receive sync ``version`` from learner rank 0 and load it.

        The HF engine takes all buckets in one load; a vLLM engine's workers load
        each bucket as it arrives (``rollout.vllm_sync``).
        """
        specs = [BucketSpec.from_plain(p) for p in plan]
        engine = self.worker.engine
        if hasattr(engine, "receive_weights"):
            self.partial = True
            engine.receive_weights(specs, version)
            self.worker.weight_version, self.partial = version, False
            return version
        if self.group is None:
            raise RuntimeError("pull_weights before join_sync")
        weights = pull_weights(self.group, specs, version, self.worker.weight_version, self.inbox)
        return self.load_weights(weights, version)

    def engine_weights(self) -> dict[str, torch.Tensor]:
        """The HF engine's current weights, for checks."""
        return {k: v.detach().clone() for k, v in self.worker.engine.model.state_dict().items()}


class RewardActor:
    """A RewardWorker: CPU only, stateless between calls, so restarts are free."""

    def __init__(self, cfg: Config, splits: Mapping[str, str | Path]):
        from r2dist.workers.reward_worker import RewardWorker

        self.worker = RewardWorker(cfg, splits)

    def ping(self) -> bool:
        return True

    def score(self, split: str, ids: Sequence[str], responses: Sequence[str]):
        return self.worker.score(split, ids, responses)


def _rows(parts):
    """Per-row tensors from per-rank object refs (resolved here, not in the driver) or a list."""
    import ray

    if parts is None:
        return None
    if parts and isinstance(parts[0], ray.ObjectRef):
        return [row for part in ray.get(list(parts)) for row in part]
    return list(parts)


class LearnerActor:
    """One rank of the learner group: torch.distributed set up, then a Learner."""

    def __init__(self, rank: int, world_size: int):
        self.rank, self.world_size = rank, world_size
        self.learner = None
        self.group: SyncGroup | None = None
        self.staging = Staging()  # rank 0's send buffers, reused by every sync

    def endpoint(self) -> tuple[str, int]:
        """Rank 0's address and a free port, for torch.distributed's rendezvous."""
        return free_endpoint()

    def setup(
        self,
        cfg: Config,
        stage: str,
        policy_path: str | Path,
        splits: Mapping[str, str | Path],
        ref_path: str | Path | None,
        master: tuple[str, int],
    ) -> None:
        os.environ.update(
            MASTER_ADDR=master[0],
            MASTER_PORT=str(master[1]),
            RANK=str(self.rank),
            # Ray gives each rank only its own GPU(s): the local device is always 0.
            LOCAL_RANK="0",
            WORLD_SIZE=str(self.world_size),
        )
        os.environ.setdefault("DS_ACCELERATOR", "cuda" if torch.cuda.is_available() else "cpu")
        if cfg.learner.backend == "deepspeed":
            import deepspeed

            deepspeed.init_distributed(dist_backend=sync_backend())
        elif self.world_size > 1:
            raise ValueError("learner.num_ranks > 1 needs learner.backend=deepspeed")
        from r2dist.workers.learner import Learner

        self.learner = Learner(
            cfg, stage, policy_path, splits, ref_path, self.rank, self.world_size
        )

    # ----------------------------------------------------------------- the Learner's methods

    def sft_step(self, split: str, ids: Sequence[str]) -> dict[str, float]:
        return self.learner.sft_step(split, ids)

    def logprobs(self, batch, reference: bool) -> list[torch.Tensor]:
        return self.learner.logprobs(batch, reference)

    def grpo_update(self, batch, old_logp, ref_logp, advantages) -> dict[str, float]:
        return self.learner.grpo_update(batch, _rows(old_logp), _rows(ref_logp), advantages)

    def weights(self) -> dict[str, torch.Tensor] | None:
        weights = self.learner.weights()  # every rank gathers; rank 0 returns
        return weights if self.rank == 0 else None

    def export(self, path: Path) -> None:
        self.learner.export(path)

    def save(self, path: Path) -> None:
        self.learner.save(path)

    def load_state(self, path: Path) -> None:
        self.learner.load_state(path)

    def skipped_steps(self) -> int:
        return self.learner.skipped_steps

    # ----------------------------------------------------------------- weight sync (rank 0 sends)

    def sync_plan(self, bucket_mb: float) -> list:
        return [spec.as_plain() for spec in sync_plan(self.learner.engine.model, bucket_mb)]

    def join_sync(self, host: str, port: int, size: int, timeout_s: float) -> None:
        self.group = None
        self.group = SyncGroup(host, port, 0, size, sync_backend(), timeout_s)

    def push_weights(self, plan: list, version: int) -> int:
        specs = [BucketSpec.from_plain(p) for p in plan]
        group = self.group if self.rank == 0 else None
        return push_weights(self.learner.engine.model, specs, version, group, self.staging)
