"""GRPO's rollouts, sampled up to ``algorithm.max_staleness`` steps ahead of the learner.

The schedule is one order of calls that both runtimes follow. At the start of
step t the controller submits the batches of steps up to t + k (each with the
weights of every sync submitted before it: version t for the batch of t + k),
then waits for the batch of step t and trains on it. With k = 0 that is the
synchronous step. Under Ray a submitted batch generates on the rollout actors
while the learner trains; locally it is generated at once, in the same order,
so both runtimes train on the same batches.

A batch is trained on only while its staleness (the learner's version minus the
version that sampled it) is at most k; a staler one (a rollout worker revived at
another version) is dropped, counted and sampled again. Batches in flight at a
checkpoint are saved with it (``inflight.json``): a resumed run trains on exactly
what the uninterrupted run did.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

from r2dist.config import Config
from r2dist.data.io import Dataset
from r2dist.rollout.base import Generation, SamplingParams
from r2dist.train.checkpoint import write_json_atomic
from r2dist.train.data_order import step_ids, step_seed
from r2dist.workers.rollout_worker import Rollouts

log = logging.getLogger(__name__)

INFLIGHT_FILE = "inflight.json"


class Pending(Protocol):
    def result(self) -> Rollouts: ...


@dataclass
class _Submitted:
    pending: Pending
    row_ids: list[str]


@dataclass
class SampledBatch:
    """The responses of one step, prompt-major, and the policy version that sampled each."""

    step: int
    row_ids: list[str]  # the prompt id of each response
    responses: list[Generation]
    versions: list[int]  # per response: the learner updates behind its sampling weights
    generate_s: float  # the rollout workers' generation time

    @property
    def version(self) -> int:
        """The batch's version: a batch of mixed versions (a revived worker) counts as its stalest."""
        return min(self.versions)

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "responses": [asdict(r) for r in self.responses]}

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> SampledBatch:
        return cls(**{**obj, "responses": [Generation(**r) for r in obj["responses"]]})


class RolloutQueue:
    """Batches submitted ahead of the learner, at most ``max_staleness`` steps.

    ``first_step``: the stage step this run starts at; the rollout workers were built
    from the weights of that many updates, which their engines call version 0.
    """

    def __init__(
        self,
        cfg: Config,
        train: Dataset,
        rollout,
        first_step: int,
        end_step: int,
        restored: list[SampledBatch] = (),
    ):
        self.cfg = cfg
        self.k = cfg.algorithm.max_staleness
        self.ids = [s.id for s in train.samples]
        self.rollout = rollout
        self.first_step, self.end_step = first_step, end_step
        self.pending: dict[int, _Submitted | SampledBatch] = {b.step: b for b in restored}
        self.next_step = max(self.pending, default=first_step - 1) + 1
        self.dropped = 0

    def fill(self, step: int) -> None:
        """Submit every batch up to step + k not submitted yet."""
        last = min(step + self.k, self.end_step - 1)
        while self.next_step <= last:
            self.pending[self.next_step] = self._submit(self.next_step)
            self.next_step += 1

    def take(self, step: int) -> SampledBatch:
        """Step ``step``'s batch (waiting for it), fresh enough for a learner at version ``step``."""
        batch = self._resolve(step, self.pending.pop(step))
        if step - batch.version > self.k:
            self.dropped += 1
            log.warning(
                "grpo step %d: batch sampled by version %d is %d versions behind the learner "
                "(algorithm.max_staleness=%d); dropped and sampled again",
                step, batch.version, step - batch.version, self.k,
            )
            batch = self._resolve(step, self._submit(step))
        return batch

    def save(self, checkpoint: Path) -> None:
        """Write the batches in flight into ``checkpoint`` (waiting for them); none at k = 0."""
        if not self.pending:
            return
        batches = [self._resolve(s, p) for s, p in sorted(self.pending.items())]
        self.pending = {b.step: b for b in batches}
        write_json_atomic(checkpoint / INFLIGHT_FILE, [b.to_json() for b in batches])

    def _submit(self, step: int) -> _Submitted:
        cfg, G = self.cfg, self.cfg.rollout.group_size
        ids = step_ids(self.ids, cfg.grpo.prompts_per_step, cfg.seed, "grpo", step)
        pending = self.rollout.submit("train", ids, G, sampling_params(cfg, step))
        return _Submitted(pending, [i for i in ids for _ in range(G)])

    def _resolve(self, step: int, item: _Submitted | SampledBatch) -> SampledBatch:
        if isinstance(item, SampledBatch):
            return item
        rollouts = item.pending.result()
        responses = [g for group in rollouts.groups for g in group]
        # Engine version 0 is the weights the workers were built from.
        versions = [g.version or self.first_step for g in responses]
        return SampledBatch(step, item.row_ids, responses, versions, rollouts.generate_s)


def sampling_params(cfg: Config, step: int) -> SamplingParams:
    r = cfg.rollout
    return SamplingParams(r.temperature, r.top_p, r.max_new_tokens, False, step_seed(cfg.seed, "grpo", step))


def load_inflight(checkpoint: Path | None) -> list[SampledBatch]:
    """The batches a checkpoint saved in flight (none for a synchronous run's)."""
    path = checkpoint / INFLIGHT_FILE if checkpoint is not None else None
    if path is None or not path.is_file():
        return []
    try:
        return [SampledBatch.from_json(obj) for obj in json.loads(path.read_text())]
    except (ValueError, TypeError, KeyError) as exc:
        raise ValueError(f"{path}: not a list of in-flight batches ({exc})") from None
