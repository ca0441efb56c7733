"""M reward actors scoring chunks of a batch in parallel, never failing a step.

A batch is cut into one contiguous chunk per actor. Each ``score`` call has
``reward.timeout_s`` in all. A chunk whose reward function raises, or that is
not back in time, gets the floor reward (what an unparseable answer gets:
``accuracy_floor``, format 0, invalid) and counts in ``reward/failed_chunks``.
A chunk whose actor died is sent again once Ray has restarted the actor
(``ray.max_restarts``; the restart does not count against the timeout). A
timed-out actor is restarted too, since a reward function stuck in a loop would
otherwise hold it; the next call waits for it to come back.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import ray
from ray.exceptions import RayActorError, RayTaskError

from r2dist.config import Config, RewardConfig
from r2dist.rewards.batch import RewardBatch
from r2dist.rewards.physics import accuracy_floor, term_names
from r2dist.runtime.actors import RewardActor
from r2dist.runtime.gather import RESTART_WAIT_S, gather, wait_alive
from r2dist.tracking import keys
from r2dist.workers.distributed import shard

log = logging.getLogger(__name__)


def floor_batch(n: int, cfg: RewardConfig) -> RewardBatch:
    """``n`` rows scored as unparseable answers (with the terms the built-in reward logs)."""
    floor = np.full(n, accuracy_floor(cfg))
    zero = np.zeros(n)
    return RewardBatch(
        floor, zero, floor, np.zeros(n, dtype=bool), dict.fromkeys(term_names(cfg), zero)
    )


class RewardPool:
    """The RewardWorker's ``score`` over M actors, plus ``metrics()``."""

    def __init__(self, cfg: Config, splits: Mapping[str, str | Path]):
        self.cfg = cfg
        actor = ray.remote(RewardActor).options(
            num_cpus=cfg.ray.num_cpus_per_reward,
            max_restarts=cfg.ray.max_restarts,
            max_task_retries=0,
        )
        self.actors = [actor.remote(cfg, dict(splits)) for _ in range(cfg.reward.num_workers)]
        gather([a.ping.remote() for a in self.actors])
        self.failed_chunks = 0
        self._restarting: set[int] = set()  # actors killed after a timeout

    def metrics(self) -> dict[str, float]:
        return {keys.REWARD_FAILED_CHUNKS: float(self.failed_chunks)}

    def score(self, split: str, ids: Sequence[str], responses: Sequence[str]) -> RewardBatch:
        ids, responses = list(ids), list(responses)
        if len(ids) != len(responses):
            raise ValueError(f"got {len(responses)} responses for {len(ids)} samples")
        self._await_restarts()
        m = len(self.actors)
        chunks = [c for c in (shard(len(ids), i, m) for i in range(m)) if c.start < c.stop]
        deadline = time.monotonic() + self.cfg.reward.timeout_s
        results: dict[int, RewardBatch] = {}
        pending = {self._submit(j, chunks[j], split, ids, responses): j for j in range(len(chunks))}
        retried: set[int] = set()
        while pending:
            ready, _ = ray.wait(
                list(pending), num_returns=1, timeout=max(0.0, deadline - time.monotonic())
            )
            if not ready:
                break
            j = pending.pop(ready[0])
            try:
                results[j] = ray.get(ready[0])
            except RayActorError:
                if j in retried:
                    self._floor(results, j, chunks[j], "its actor died twice")
                else:
                    retried.add(j)
                    deadline += self._wait_restart(j)  # a restart is not reward time
                    pending[self._submit(j, chunks[j], split, ids, responses)] = j
            except RayTaskError as exc:
                self._floor(results, j, chunks[j], f"the reward function raised {exc.cause!r}")
        for j in pending.values():
            self._floor(
                results, j, chunks[j], f"no answer in reward.timeout_s={self.cfg.reward.timeout_s}"
            )
            ray.kill(self.actors[j], no_restart=False)
            self._restarting.add(j)
        return RewardBatch.concat([results[j] for j in range(len(chunks))])

    def _wait_restart(self, j: int) -> float:
        """Seconds spent waiting for actor ``j`` to come back; raises if it cannot."""
        start = time.monotonic()
        wait_alive(self.actors[j], RESTART_WAIT_S)
        return time.monotonic() - start

    def _await_restarts(self) -> None:
        for j in sorted(self._restarting):
            self._wait_restart(j)
        self._restarting.clear()

    def _submit(self, j: int, rows: slice, split: str, ids: list, responses: list) -> ray.ObjectRef:
        """Chunk ``j`` goes to actor ``j`` (a restarted actor keeps its handle)."""
        return self.actors[j].score.remote(split, ids[rows], responses[rows])

    def _floor(self, results: dict[int, RewardBatch], j: int, rows: slice, why: str) -> None:
        log.warning(
            "reward chunk %d (%d responses) gets the floor reward: %s",
            j,
            rows.stop - rows.start,
            why,
        )
        results[j] = floor_batch(rows.stop - rows.start, self.cfg.reward)
        self.failed_chunks += 1

    def shutdown(self) -> None:
        for a in self.actors:
            ray.kill(a, no_restart=True)
        self.actors = []
