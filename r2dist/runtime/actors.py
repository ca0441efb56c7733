"""The Ray actor classes: the local worker classes plus what distribution needs.

Each wraps one worker of ``r2dist.workers`` and adds only process set-up
(torch.distributed for the learner ranks) and the weight-transfer endpoints
(``r2dist.sync``); the math stays in the workers. The group modules beside this one turn these into
actors (``ray.remote(cls).options(...)``) and hide them behind proxies.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from r2dist import faults
from r2dist.config import Config
from r2dist.rollout.base import SamplingParams
from r2dist.sync.broadcast import free_endpoint, tcp_store
from r2dist.sync.client import RolloutClient
from r2dist.sync.senders import SenderSpec, WeightSender, make_sender

if TYPE_CHECKING:
    from r2dist.workers.learner import LearnerSpec
    from r2dist.workers.learner_stats import GRPOStats, SFTStats
    from r2dist.workers.rollout_worker import Rollouts


ENGINE_EXIT_S = 20.0  # how long a stopped engine's processes get to exit on their own


class StaleWeightsError(RuntimeError):
    """A rollout worker asked to generate with weights other than the controller's version."""


def sync_backend() -> str:
    return "nccl" if torch.cuda.is_available() else "gloo"


class RolloutActor:
    """A RolloutWorker whose engine receives weights through ``r2dist.sync``.

    The four sync methods are the client's targets (``sync.client.RolloutClient``)
    and go straight to the engine, which owns its transfer.
    """

    def __init__(
        self, cfg: Config, model_path: str | Path, splits: Mapping[str, str | Path], device_key: int
    ):
        from r2dist.workers.rollout_worker import RolloutWorker

        faults.arm()
        self.worker = RolloutWorker(cfg, model_path, splits, device_key)
        self.partial = False  # a sync failed half-way: the engine's weights are mixed
        self._incarnation = uuid.uuid4().hex  # changes when Ray restarts this actor

    def incarnation(self) -> str:
        return self._incarnation

    def ping(self) -> int:
        """The weight version held (0 = as loaded from the model path)."""
        return self.worker.weight_version

    def sample(
        self, split: str, ids: Sequence[str], n: int, params: SamplingParams, version: int
    ) -> Rollouts:
        faults.reached("rollout.sample")
        if self.partial or self.worker.weight_version != version:
            state = "partial" if self.partial else f"version {self.worker.weight_version}"
            raise StaleWeightsError(
                f"rollout worker holds {state} weights; the controller expects version {version}"
            )
        return self.worker.sample(split, ids, n, params)

    def sleep(self) -> None:
        self.worker.sleep()

    def shutdown(self) -> None:
        """Stop the engine, then wait for every process it started (vLLM's engine core
        and its workers) to exit, killing stragglers: the next group's engines may share
        this GPU and must not profile memory an old process still holds."""
        import psutil

        children = psutil.Process().children(recursive=True)
        self.worker.shutdown()
        _, alive = psutil.wait_procs(children, timeout=ENGINE_EXIT_S)
        for proc in alive:
            proc.kill()
        psutil.wait_procs(alive, timeout=ENGINE_EXIT_S)

    def pid(self) -> int:
        """This actor's process (its engine's processes are its children)."""
        return os.getpid()

    def load_weights(self, weights: Mapping[str, torch.Tensor], version: int) -> int:
        """A sync through the object store (weights from the driver, e.g. a checkpoint)."""
        self.partial = True
        self.worker.load_weights(weights, version)
        self.partial = False
        return version

    def init_weight_transfer_engine(self, init_info: dict) -> None:
        self.worker.engine.init_weight_transfer_engine(init_info)

    def start_weight_update(self, version: int) -> None:
        faults.reached("rollout.sync_start")
        self.worker.engine.start_weight_update(version)
        self.partial = True

    def update_weights(self, update_info: dict) -> None:
        self.worker.engine.update_weights(update_info)

    def finish_weight_update(self, version: int) -> None:
        faults.reached("rollout.sync_finish")
        self.worker.engine.finish_weight_update(version)
        self.partial = False

    def engine_weights(self) -> dict[str, torch.Tensor]:
        """The HF engine's current weights, for checks."""
        return {k: v.detach().clone() for k, v in self.worker.engine.model.state_dict().items()}


class RewardActor:
    """A RewardWorker: CPU only, stateless between calls, so restarts are free."""

    def __init__(self, cfg: Config, splits: Mapping[str, str | Path]):
        from r2dist.workers.reward_worker import RewardWorker

        faults.arm()
        self.worker = RewardWorker(cfg, splits)

    def ping(self) -> bool:
        return True

    def score(self, split: str, ids: Sequence[str], responses: Sequence[str]):
        faults.reached("reward.score")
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
        faults.arm()
        self.rank, self.world_size = rank, world_size
        self.learner = None
        self.sender: WeightSender | None = None

    def endpoint(self) -> tuple[str, int]:
        """Rank 0's address and a free port, for torch.distributed's rendezvous."""
        return free_endpoint()

    def setup(self, cfg: Config, learns: LearnerSpec, master: tuple[str, int]) -> None:
        os.environ.update(
            MASTER_ADDR=master[0],
            MASTER_PORT=str(master[1]),
            RANK=str(self.rank),
            # Ray gives each rank only its own GPU(s): the local device is always 0.
            LOCAL_RANK="0",
            WORLD_SIZE=str(self.world_size),
        )
        os.environ.setdefault("DS_ACCELERATOR", "cuda" if torch.cuda.is_available() else "cpu")
        if cfg.learner.backend != "deepspeed" and self.world_size > 1:
            raise ValueError("learner.num_ranks > 1 needs learner.backend=deepspeed")
        # The rendezvous store of rank 0 listens on its node address only (then
        # DeepSpeed, if used, adopts the initialised group).
        store = tcp_store(*master, self.world_size, self.rank == 0, 1800.0)
        torch.distributed.init_process_group(
            sync_backend(), store=store, rank=self.rank, world_size=self.world_size
        )
        if cfg.learner.backend == "deepspeed":
            import deepspeed

            deepspeed.init_distributed(dist_backend=sync_backend())
        from r2dist.workers.learner import Learner

        self.learner = Learner(cfg, learns, self.rank, self.world_size)

    # ----------------------------------------------------------------- the Learner's methods

    def sft_step(self, split: str, ids: Sequence[str]) -> SFTStats:
        return self.learner.sft_step(split, ids)

    def logprobs(self, batch, reference: bool) -> list[torch.Tensor]:
        return self.learner.logprobs(batch, reference)

    def grpo_update(self, batch, old_logp, ref_logp, advantages) -> GRPOStats:
        faults.reached("learner.update")
        return self.learner.grpo_update(batch, _rows(old_logp), _rows(ref_logp), advantages)

    def full_state_dict(self) -> dict[str, torch.Tensor] | None:
        """The consolidated weights from rank 0; None from the others (nothing to ship)."""
        weights = self.learner.full_state_dict()  # every rank gathers; rank 0 returns
        return weights if self.rank == 0 else None

    def export(self, path: Path) -> None:
        self.learner.export(path)

    def save(self, path: Path) -> None:
        self.learner.save(path)
        faults.reached("learner.save")

    def load_state(self, path: Path) -> None:
        self.learner.load_state(path)

    def skipped_steps(self) -> int:
        return self.learner.skipped_steps

    # ----------------------------------------------------------------- weight transfer

    def init_transfer(self, spec: SenderSpec, engines: Sequence) -> None:
        """Build this rank's sender for ``engines`` (rollout actor handles); rank 0
        rendezvouses with them, the others prepare their side."""
        self.shutdown_transfer()
        client = RolloutClient(engines, stride=spec.ranks_per_engine)
        self.sender = make_sender(spec, self.learner.engine.model, client)

    def send_weights(self, version: int) -> int:
        """Every rank calls this for every sync; rank 0 drives the engines."""
        if self.sender is None:
            raise RuntimeError("send_weights before init_transfer")
        faults.reached("learner.sync")
        self.sender.client.version = version
        self.learner.before_sync()
        try:
            self.sender.send_weights()
        finally:  # a failed transfer (an engine died) leaves this rank ready for the next
            self.learner.after_sync()
        return version

    def shutdown_transfer(self) -> None:
        if self.sender is not None:
            self.sender.shutdown()
            self.sender = None
