"""A test seam: a worker process SIGKILLs itself at a named point, the Nth time it gets there.

Off unless the environment variable ``R2DIST_FAULT`` names a JSON file such as
``{"point": "rollout.sync_start", "nth": 1}``. Every Ray actor reads it once, when
it starts (``arm``); ``reached(point)`` is then a counter and a compare in the
armed process and one ``is None`` test everywhere else. The process that gets
there first claims the fault by renaming the file to ``PATH.fired`` (atomic: one
process fires, and the actor Ray restarts finds nothing to arm), then kills
itself with SIGKILL, as the OOM killer or a lost node would: no exception, no
cleanup. With ``"target": "engine"`` it SIGKILLs its child processes instead (a
vLLM engine's engine core) and carries on, as when a GPU fault takes the engine
alone. ``tests/test_fault_matrix.py`` and the vLLM CPU tier drive it; the points
are ``POINTS``.
"""

from __future__ import annotations

import json
import os
import signal

import psutil

ENV = "R2DIST_FAULT"

# point -> the moment it marks (docs/ray.md, "Fault matrix")
POINTS = {
    "rollout.sample": "a rollout worker starts generating a batch",
    "rollout.sync_start": "a rollout worker is told a weight sync begins (before the first chunk)",
    "rollout.sync_chunk": "a rollout worker has the first chunk's header, its bytes in flight "
    "(a vLLM engine: the chunk is handed to the engine next)",
    "rollout.sync_finish": "a rollout worker has every chunk, before it commits the version",
    "reward.score": "a reward worker starts scoring its chunk",
    "learner.update": "a learner rank starts its GRPO update",
    "learner.sync": "a learner rank starts sending the weights",
    "learner.save": "a learner rank has written its checkpoint files, before COMPLETE",
}

TARGETS = ("self", "engine")

_armed: tuple[str, int, str, str] | None = None  # (point, nth, file, target) where it may fire
_count = 0


def arm() -> None:
    """Read the fault file named by ``R2DIST_FAULT``, if any (once per actor process)."""
    global _armed, _count
    path = os.environ.get(ENV)
    if not path or not os.path.isfile(path):
        return
    with open(path, encoding="utf-8") as f:
        spec = json.load(f)
    if spec["point"] not in POINTS:
        raise ValueError(f"{ENV}: unknown fault point '{spec['point']}' (one of {sorted(POINTS)})")
    target = spec.get("target", "self")
    if target not in TARGETS:
        raise ValueError(f"{ENV}: unknown fault target '{target}' (one of {list(TARGETS)})")
    _armed, _count = (spec["point"], int(spec.get("nth", 1)), path, target), 0


def reached(point: str) -> None:
    """Kill this process (or its children) here if it is armed for ``point`` and this is the
    Nth time."""
    global _armed, _count
    if _armed is None or _armed[0] != point:
        return
    _count += 1
    if _count < _armed[1]:
        return
    (_, _, path, target), _armed = _armed, None
    try:
        os.rename(path, path + ".fired")  # claim it: another armed process may race here
    except FileNotFoundError:
        return
    if target == "self":
        os.kill(os.getpid(), signal.SIGKILL)
    for child in psutil.Process().children():
        child.send_signal(signal.SIGKILL)
