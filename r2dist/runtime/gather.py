"""Gathering the results of several Ray actor calls, and waiting for a restarting actor."""

from __future__ import annotations

import time
from collections.abc import Sequence

import ray
from ray.exceptions import ActorUnavailableError, RayActorError, RayTaskError

RESTART_WAIT_S = 300.0  # how long a restarting actor may take to come back


class CallFailed(RuntimeError):
    """Call ``index`` of a ``gather`` failed with ``cause``."""

    def __init__(self, index: int, cause: Exception):
        super().__init__(f"call {index} failed: {cause}")
        self.index, self.cause = index, cause


def actor_died(exc: Exception) -> bool:
    """Whether ``exc`` says the called actor itself died (or is restarting).

    Not a ``RayTaskError``: one of those means the task ran and raised, and Ray makes
    it an instance of its cause's type too, so the error of a live actor whose own
    call to a dead actor failed is also a ``RayActorError``.
    """
    return isinstance(exc, RayActorError) and not isinstance(exc, RayTaskError)


def gather(refs: Sequence[ray.ObjectRef]) -> list:
    """Results in order. The first failure raises ``CallFailed`` at once: its peers may
    be blocked in a collective waiting for the failed one, so waiting for all would hang."""
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        try:
            ray.get(ready[0])
        except (RayActorError, RayTaskError) as exc:
            raise CallFailed(list(refs).index(ready[0]), exc) from exc
    return ray.get(list(refs))


def gather_each(refs: Sequence[ray.ObjectRef]) -> tuple[dict[int, object], dict[int, Exception]]:
    """(results, failures) by position: independent calls, one failure does not stop the rest."""
    results: dict[int, object] = {}
    failures: dict[int, Exception] = {}
    for i, ref in enumerate(refs):
        try:
            results[i] = ray.get(ref)
        except (RayActorError, RayTaskError) as exc:
            failures[i] = exc
    return results, failures


def wait_alive(actor, timeout_s: float):
    """Block until a (restarting) actor answers ``ping``; RayActorError if it stays dead."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return ray.get(actor.ping.remote(), timeout=max(deadline - time.monotonic(), 0.1))
        except ActorUnavailableError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
