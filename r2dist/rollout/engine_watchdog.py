"""End the process that owns a vLLM engine when the engine's own process dies.

vLLM runs the model in an engine-core process that this process drives over a
socket. Killed (the OOM killer, a lost GPU), it leaves its client waiting: on
vLLM's CPU build a ``generate`` after the engine core was SIGKILLed waited,
without an error, for the 8 minutes it was watched. Nothing above can tell that
wait from a long generation, so the owner of the engine ends itself instead, as
if it had been killed with its engine: under Ray the rollout actor dies, Ray
restarts it with a fresh engine and the rollout group re-syncs and retries its
share (``runtime.rollout_group``); under ``runtime=local`` the run stops with one
line and ``resume=auto`` continues it from its last checkpoint.

A thread polls the engine's processes once a second (``psutil``; waiting on them
would reap them under vLLM's own process monitor); it is stopped before the
engine is shut down on purpose.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
from collections.abc import Sequence

import psutil

log = logging.getLogger(__name__)

POLL_S = 1.0
EXIT_CODE = 75  # EX_TEMPFAIL: the work can be retried (Ray restarts the actor)


def started_processes(before: set[int]) -> list[psutil.Process]:
    """This process's children that are not in ``before`` (the pids seen before the engine
    was built): the engine's processes."""
    return [p for p in psutil.Process().children() if p.pid not in before]


def child_pids() -> set[int]:
    return {p.pid for p in psutil.Process().children()}


def is_dead(proc: psutil.Process) -> bool:
    try:
        return proc.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


class EngineWatchdog:
    """Polls ``processes``; the first one found dead ends this process (``_end``)."""

    def __init__(self, processes: Sequence[psutil.Process]):
        self.processes = list(processes)
        self._stopped = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="r2dist-engine-watchdog", daemon=True)
        if self.processes:
            self._thread.start()

    def stop(self) -> None:
        """The engine is being shut down on purpose: its processes may now exit."""
        self._stopped.set()

    def _watch(self) -> None:
        while not self._stopped.wait(POLL_S):
            dead = next((p for p in self.processes if is_dead(p)), None)
            if dead is not None and not self._stopped.is_set():
                self._end(dead)

    def _end(self, dead: psutil.Process) -> None:
        """Kill what is left of the engine, say why in one line, and exit at once: the
        thread blocked in vLLM cannot be woken, and no cleanup of a dead engine helps."""
        for proc in psutil.Process().children(recursive=True):
            with contextlib.suppress(psutil.NoSuchProcess):
                proc.kill()
        message = (
            f"vLLM's engine process (pid {dead.pid}) died; this process (pid {os.getpid()}) exits with "
            f"code {EXIT_CODE} so that Ray restarts it with a new engine (runtime=local: the run "
            "stops here; rerun with resume=auto to continue from the last checkpoint)"
        )
        log.error(message)
        print(f"r2dist: {message}", file=sys.stderr, flush=True)
        os._exit(EXIT_CODE)
