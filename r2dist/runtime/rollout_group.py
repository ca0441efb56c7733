"""R rollout workers behind one proxy with the RolloutWorker's methods.

``generate`` splits the prompts across the workers in order and concatenates
their answers; ``submit`` starts the same and returns at once (the asynchronous
schedule's rollouts, ``r2dist.train.rollout_queue``). Given the learner group's ``WeightsHandle``, ``load_weights``
has the learner ranks build their weight senders for the workers (once per
learner group and set of member processes: ``r2dist.sync``, whose backend the layout picks)
and send; learner rank 0 drives the workers directly, and the tensors never
pass through the driver.

Versions: every worker holds a weight version; ``generate`` sends the version
the controller last loaded, and a worker holding another (a restart, a failed
sync) refuses, so a batch never mixes weights. A worker that dies is restarted
by Ray (``ray.max_restarts``), re-synced from the learner, and its share of the
call retried; a sync it died in is sent again, at the same version, to every
member without it (docs/ray.md, "Fault matrix").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path

import ray
from ray.exceptions import RayActorError
from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

from r2dist.config import Config
from r2dist.rollout.base import Generation, SamplingParams
from r2dist.runtime.actors import RolloutActor, StaleWeightsError
from r2dist.runtime.gather import RESTART_WAIT_S, gather, gather_each, wait_alive
from r2dist.runtime.learner_group import WeightsHandle
from r2dist.runtime.placement import rollout_gpus
from r2dist.workers.distributed import shard
from r2dist.workers.rollout_worker import Rollouts

SEED_STRIDE = 1_000_003  # worker i samples with seed + i * SEED_STRIDE; worker 0 as local mode
DRAIN_S = 10.0  # after a failed transfer, how long a member may take to answer a ping
SHUTDOWN_S = 60.0  # how long the engines get to stop their processes before the kill


class RolloutGroupError(RuntimeError):
    """A rollout worker could not be brought back."""


def _recoverable(exc: Exception) -> bool:
    return isinstance(exc, RayActorError | StaleWeightsError)


class PendingRollouts:
    """One step's generation in flight on the rollout workers.

    A worker that fails (killed, or left with stale weights) is revived and re-synced
    by the group, and its share generated again, at the group's current version.
    """

    def __init__(
        self, group: RolloutGroup, split: str, chunks: dict[int, list[str]], n: int, params: SamplingParams
    ):
        self.group, self.split, self.chunks, self.n, self.params = group, split, chunks, n, params
        self.results: dict[int, Rollouts] = {}
        self.todo: list[int] = []
        self.refs: list[ray.ObjectRef] = []

    def start(self, workers: list[int]) -> None:
        g = self.group
        self.todo = workers
        self.refs = [
            g.actors[i].sample.remote(
                self.split,
                self.chunks[i],
                self.n,
                dataclasses.replace(self.params, seed=self.params.seed + i * SEED_STRIDE),
                g.version,
            )
            for i in workers
        ]

    def result(self) -> Rollouts:
        for _ in range(self.group.cfg.ray.max_restarts + 1):
            done, failed = gather_each(self.refs)
            self.results.update({self.todo[pos]: out for pos, out in done.items()})
            if not failed:
                parts = [self.results[i] for i in sorted(self.chunks)]
                groups = [group for part in parts for group in part.groups]
                # Workers generate side by side: the step waited for the slowest.
                return Rollouts(groups, max(part.generate_s for part in parts))
            self.group._recover({self.todo[pos]: exc for pos, exc in failed.items()})
            self.start([i for i in self.chunks if i not in self.results])
        raise RolloutGroupError(
            f"rollout workers {sorted(set(self.chunks) - set(self.results))} kept failing"
        )


class RolloutGroup:
    def __init__(
        self,
        cfg: Config,
        model_path: str | Path,
        splits: Mapping[str, str | Path],
        placement,
        bundles: Sequence[int],
    ):
        self.cfg = cfg
        self.bundles = list(bundles)
        actor = ray.remote(RolloutActor)
        self.actors = [
            actor.options(
                num_cpus=cfg.ray.num_cpus_per_rollout,
                num_gpus=rollout_gpus(cfg),
                max_restarts=cfg.ray.max_restarts,
                max_task_retries=0,
                scheduling_strategy=PlacementGroupSchedulingStrategy(
                    placement, placement_group_bundle_index=b
                ),
            ).remote(cfg, model_path, dict(splits), b)
            for b in bundles
        ]
        self._incarnations = gather([a.incarnation.remote() for a in self.actors])
        self.version = 0
        self._source: WeightsHandle | ray.ObjectRef | None = None  # what the last load sent
        self._group_key: tuple | None = None

    # ----------------------------------------------------------------- generation

    def generate(
        self, split: str, ids: Sequence[str], n: int, params: SamplingParams
    ) -> list[list[Generation]]:
        return self.submit(split, ids, n, params).result().groups

    def submit(self, split: str, ids: Sequence[str], n: int, params: SamplingParams) -> PendingRollouts:
        """Start generating now, with the weights of every sync submitted before this call
        (an actor runs its calls in order); ``result()`` waits."""
        ids = list(ids)
        r = len(self.actors)
        chunks = {i: ids[shard(len(ids), i, r)] for i in range(r)}
        pending = PendingRollouts(self, split, {i: c for i, c in chunks.items() if c}, n, params)
        pending.start(list(pending.chunks))
        return pending

    def sleep(self) -> None:
        """Every engine sleeps for the learner phase (``RolloutEngine.sleep``). One that
        died is left alone: it is revived, with weights, by the next sync. Engines that
        never sleep get no call: it would queue behind a generation in flight (the
        asynchronous schedule's next batch) and hold the learner until that ended."""
        if not self.cfg.rollout.sleep_when_idle:
            return
        _, failed = gather_each([a.sleep.remote() for a in self.actors])
        errors = [exc for exc in failed.values() if not isinstance(exc, RayActorError)]
        if errors:
            raise errors[0]

    def _recover(self, failures: dict[int, Exception]) -> None:
        """Wait for restarted workers and bring them to the current weights (a sync since
        the failure may have done that already)."""
        behind = []
        for i, exc in failures.items():
            if not _recoverable(exc):
                raise exc
            try:
                held = self._revive(i)
            except RayActorError as dead:
                raise RolloutGroupError(
                    f"rollout worker {i} died and cannot be restarted (ray.max_restarts="
                    f"{self.cfg.ray.max_restarts}): {dead}"
                ) from exc
            if held != self.version:
                behind.append(i)
        if behind:
            self._send(self.version, sorted(behind))

    def _revive(self, i: int) -> int:
        """Wait for restarted worker ``i``, note which incarnation it is; its weight version."""
        held = wait_alive(self.actors[i], RESTART_WAIT_S)
        self._incarnations[i] = ray.get(self.actors[i].incarnation.remote())
        return held

    # ----------------------------------------------------------------- weights

    def load_weights(self, weights, version: int) -> int:
        """Bring every worker to ``version``: by broadcast from the learner group when
        given its ``WeightsHandle``, else the mapping through the object store."""
        self._source = weights if isinstance(weights, WeightsHandle) else ray.put(dict(weights))
        self._send(version, list(range(len(self.actors))))
        self.version = version
        return version

    def _send(self, version: int, members: list[int]) -> None:
        for _ in range(self.cfg.ray.max_restarts + 1):
            failures = (
                self._broadcast(version, members)
                if isinstance(self._source, WeightsHandle)
                else self._put(version, members)
            )
            if not failures:
                return
            self._group_key = None  # rebuild the transfer around the restarted workers
            for i in failures:
                self._revive(i)
            members = sorted(failures)
        raise RolloutGroupError(f"weight sync {version} kept failing for rollout workers {members}")

    def _put(self, version: int, members: list[int]) -> dict[int, Exception]:
        refs = [self.actors[i].load_weights.remote(self._source, version) for i in members]
        _, failed = gather_each(refs)
        return self._failures(members, failed)

    def _broadcast(self, version: int, members: list[int]) -> dict[int, Exception]:
        """One transfer from the learner group; the members to send it again (none: done)."""
        learners = self._source.learners
        error = self._join(learners, members) or learners.send_weights(version)
        if error is None:
            return {}
        # A member died mid-sync: the learner ranks have dropped the transfer (which frees
        # the members blocked in it); it is rebuilt and sent again to every member that
        # does not hold ``version``, the restarted ones and those whose sync broke.
        self._group_key = None
        died, behind = False, {}
        for i in members:
            try:
                alive = ray.get(self.actors[i].incarnation.remote(), timeout=DRAIN_S)
                held = ray.get(self.actors[i].ping.remote(), timeout=DRAIN_S)
            except Exception as exc:  # noqa: BLE001 - dead or restarting: Ray brings it back
                died, behind[i] = True, exc
                continue
            died = died or alive != self._incarnations[i]
            if alive != self._incarnations[i] or held != version:
                behind[i] = error
        if not died:
            raise error
        return behind

    def _failures(self, members: list[int], failed: dict[int, Exception]) -> dict[int, Exception]:
        out = {members[pos]: exc for pos, exc in failed.items()}
        for exc in out.values():
            if not isinstance(exc, RayActorError):
                raise exc
        return out

    def _join(self, learners, members: list[int]) -> Exception | None:
        """Have the learner ranks build a transfer to ``members`` unless they hold one to
        these very processes (a restarted worker, a new incarnation, needs a new one);
        None, or the error of a member that died meanwhile."""
        key = (learners.token, tuple((i, self._incarnations[i]) for i in members))
        if self._group_key == key:
            return None
        engines = [self.actors[i] for i in members]
        error = learners.init_transfer(engines, [self.bundles[i] for i in members])
        if error is None:
            self._group_key = key
        return error

    # ----------------------------------------------------------------- checks and teardown

    def engine_weights(self, worker: int = 0) -> dict:
        """Worker ``worker``'s engine weights in the driver (for checks)."""
        return ray.get(self.actors[worker].engine_weights.remote())

    def shutdown(self) -> None:
        """Stop every engine and wait for its processes (a killed actor's vLLM engine core
        can outlive it for a while, holding its GPU memory), then kill the actors."""
        refs = [a.shutdown.remote() for a in self.actors]
        ray.wait(refs, num_returns=len(refs), timeout=SHUTDOWN_S)  # dead or stuck: kill anyway
        for a in self.actors:
            ray.kill(a, no_restart=True)
        self.actors = []
