"""The learner group: K ranks of DeepSpeed ZeRO-3, one Learner per rank, behind one proxy.

The proxy has the Learner's methods. Every call goes to every rank with the
whole batch (ids and token lists: a few kilobytes, put in the object store
once per step); each rank trains on its own rows (``workers.distributed``).
Per-row log-probabilities stay in the object store as per-rank shards
(``ShardedRows``): the driver passes references from ``logprobs`` to
``grpo_update`` and never holds the tensors.

A rank that dies cannot be replaced (its ZeRO-3 shards die with it), so any
failure stops the run with ``LearnerGroupError``; checkpoints are marked
complete only after every rank has written, so the last complete one is intact.
The one exception is a weight transfer that fails at the rollout end (an engine
died or refused it): every rank ran its task to the end, and the rollout group
recovers.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import ray
import torch
from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

from r2dist.config import Config
from r2dist.runtime.actors import LearnerActor
from r2dist.runtime.gather import CallFailed, actor_died, gather
from r2dist.sync.backends import transfer_backend, uses_handles
from r2dist.sync.senders import SenderSpec
from r2dist.train.errors import RunError

if TYPE_CHECKING:
    from r2dist.workers.learner import LearnerSpec
    from r2dist.workers.learner_stats import GRPOStats, SFTStats

DRAIN_S = 30.0  # after a failed transfer, how long the other ranks get to leave it


class LearnerGroupError(RunError):
    """A learner rank died or failed: the run cannot go on (the CLI prints one line)."""


class ShardedRows(Sequence):
    """Per-row tensors held in the object store as one shard per rank, in row order.

    Indexing or iterating fetches them (tests, a debugger); the learner group
    passes the references to its ranks instead.
    """

    def __init__(self, refs: list[ray.ObjectRef]):
        self.refs = refs
        self._rows: list[torch.Tensor] | None = None

    def _fetch(self) -> list[torch.Tensor]:
        if self._rows is None:
            self._rows = [row for part in ray.get(self.refs) for row in part]
        return self._rows

    def __len__(self) -> int:
        return len(self._fetch())

    def __getitem__(self, index):
        return self._fetch()[index]


class WeightsHandle:
    """What ``LearnerGroup.sync_source()`` returns: a marker, not tensors.

    Given to ``RolloutGroup.load_weights`` it runs the weight transfer from the
    learner ranks to the rollout workers (``r2dist.sync``: the weights never pass
    through the driver); ``materialize()`` gathers the consolidated weights to the driver.
    The sync sends the weights the learner holds when it runs.
    """

    def __init__(self, learners: LearnerGroup):
        self.learners = learners

    def materialize(self) -> dict[str, torch.Tensor]:
        return self.learners.full_state_dict()


class LearnerGroup:
    """K ``LearnerActor`` ranks in the run's placement group."""

    def __init__(self, cfg: Config, learns: LearnerSpec, placement, bundles: Sequence[int]):
        self.cfg = cfg
        self.token = uuid.uuid4().hex  # identifies this group to the transfers built on it
        self.bundles = list(bundles)
        k = len(bundles)
        actor = ray.remote(LearnerActor)
        self.ranks = [
            actor.options(
                num_cpus=cfg.ray.num_cpus_per_learner,
                num_gpus=cfg.ray.num_gpus_per_learner,
                max_restarts=0,
                scheduling_strategy=PlacementGroupSchedulingStrategy(
                    placement, placement_group_bundle_index=b
                ),
            ).remote(rank, k)
            for rank, b in enumerate(bundles)
        ]
        master = self._call_rank0("endpoint")
        self._call("setup", cfg, learns, master)
        self._batch: tuple[object, ray.ObjectRef] | None = None

    # ----------------------------------------------------------------- calls

    def _fail(self, rank: int, exc: Exception) -> LearnerGroupError:
        self.shutdown()  # the others may wait in a collective for the failed rank forever
        what = "died" if actor_died(exc) else "failed"
        cause = str(exc).strip().splitlines()[-1 if what == "failed" else 0]
        return LearnerGroupError(
            f"learner rank {rank} {what} ({type(exc).__name__}: {cause}); the run stops here. "
            "Complete checkpoints under OUTPUT_DIR/checkpoints are intact: rerun the same "
            "command (resume=auto) to continue from the last one."
        )

    def _wait(self, refs: list[ray.ObjectRef], first_rank: int = 0) -> list:
        try:
            return gather(refs)
        except CallFailed as failed:
            raise self._fail(first_rank + failed.index, failed.cause) from failed.cause

    def _call(self, method: str, *args) -> list:
        return self._wait([getattr(r, method).remote(*args) for r in self.ranks])

    def _call_rank0(self, method: str, *args):
        return self._wait([getattr(self.ranks[0], method).remote(*args)])[0]

    def _batch_ref(self, batch) -> ray.ObjectRef:
        """One object-store copy of the step's batch for logprobs, ref logprobs and update."""
        if self._batch is None or self._batch[0] is not batch:
            self._batch = (batch, ray.put(batch))
        return self._batch[1]

    # ----------------------------------------------------------------- the Learner's methods

    def sft_step(self, split: str, ids: Sequence[str]) -> SFTStats:
        return self._call("sft_step", split, list(ids))[0]

    def logprobs(self, batch, reference: bool = False) -> ShardedRows:
        ref = self._batch_ref(batch)
        refs = [r.logprobs.remote(ref, reference) for r in self.ranks]
        self._wait(refs)  # fail fast here, not later in grpo_update
        return ShardedRows(refs)

    def grpo_update(self, batch, old_logp, ref_logp, advantages) -> GRPOStats:
        args = [_as_refs(old_logp), _as_refs(ref_logp), ray.put(advantages)]
        return self._call("grpo_update", self._batch_ref(batch), *args)[0]

    def sync_source(self) -> WeightsHandle:
        """What the controller hands ``RolloutGroup.load_weights``: the ranks send the
        weights themselves (``Learner.sync_source`` is the tensors, in one process)."""
        return WeightsHandle(self)

    def full_state_dict(self) -> dict[str, torch.Tensor]:
        """The consolidated weights in the driver (every rank gathers; rank 0 sends)."""
        return self._call("full_state_dict")[0]

    def export(self, path: Path) -> None:
        self._call("export", path)

    def save(self, path: Path) -> None:
        self._call("save", path)

    def load_state(self, path: Path) -> None:
        self._call("load_state", path)

    @property
    def skipped_steps(self) -> int:
        return self._call_rank0("skipped_steps")

    # ----------------------------------------------------------------- weight transfer (see RolloutGroup)

    def init_transfer(self, engines: Sequence, engine_bundles: Sequence[int]) -> Exception | None:
        """Every rank builds its sender for ``engines`` (rollout actors in ``engine_bundles``);
        None, or the error of an engine that died or failed to join (``_transfer``)."""
        backend = transfer_backend(self.cfg)
        if uses_handles(backend):
            strays = sorted(set(engine_bundles) - set(self.bundles))
            if strays:
                raise LearnerGroupError(
                    f"the '{backend}' weight transfer hands each engine the copy of the learner "
                    f"rank in its placement bundle, but bundles {strays} hold an engine and no "
                    "learner rank: use rollout.num_workers <= learner.num_ranks when colocated"
                )
        tp = self.cfg.rollout.tensor_parallel_size if self.cfg.rollout.engine == "vllm" else 1
        token = uuid.uuid4().hex
        specs = [
            SenderSpec(
                backend, rank, len(self.ranks), tuple(self.bundles), len(engines), tp,
                self.cfg.ray.sync_bucket_mb, self.cfg.ray.sync_timeout_s, token,
            )
            for rank in range(len(self.ranks))
        ]
        refs = [r.init_transfer.remote(spec, list(engines)) for r, spec in zip(self.ranks, specs, strict=True)]
        return self._transfer(refs, "building the weight transfer")

    def send_weights(self, version: int) -> Exception | None:
        """None, or the error of an engine that died or refused sync ``version`` (``_transfer``)."""
        return self._transfer([r.send_weights.remote(version) for r in self.ranks], f"weight sync {version}")

    def _transfer(self, refs: list[ray.ObjectRef], what: str) -> Exception | None:
        """Wait for a transfer call on every rank: None, or its error when every rank ran
        its task to the end (an engine died or refused it: the rollout group recovers).
        The ranks then drop their side of it, which frees engines still blocked in it.
        A rank that died, or that is still in the transfer ``DRAIN_S`` later, stops the run."""
        try:
            gather(refs)
            return None
        except CallFailed as failed:
            if actor_died(failed.cause):
                raise self._fail(failed.index, failed.cause) from failed.cause
            error = failed.cause
        # The ranks keep their collectives in step through a failed transfer: wait for all.
        ray.wait(refs, num_returns=len(refs), timeout=DRAIN_S)
        for rank, ref in enumerate(refs):
            if not ray.wait([ref], timeout=0)[0]:
                stuck = TimeoutError(f"still in {what} {DRAIN_S:g} s after it failed")
                raise self._fail(rank, stuck) from error
            try:
                ray.get(ref)
            except Exception as exc:  # noqa: BLE001 - a rank's own death stops the run
                if actor_died(exc):
                    raise self._fail(rank, exc) from exc
        self._wait([r.shutdown_transfer.remote() for r in self.ranks])
        return error

    def shutdown(self) -> None:
        """Close the ranks' transfers (their shared-memory files), then kill them."""
        refs = [r.shutdown_transfer.remote() for r in self.ranks]
        ray.wait(refs, num_returns=len(refs), timeout=10.0)  # dead or stuck ranks: kill anyway
        for r in self.ranks:
            ray.kill(r)
        self.ranks = []


def _as_refs(rows):
    """``ShardedRows`` travel as their per-rank references (resolved by the ranks)."""
    if rows is None:  # no separate old-logprob pass (num_iterations 1)
        return None
    return rows.refs if isinstance(rows, ShardedRows) else list(rows)
