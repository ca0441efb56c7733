"""The one error a run stops with when it cannot start or go on safely."""

from __future__ import annotations


class RunError(RuntimeError):
    """An output directory, a lock, a checkpoint or a lost learner rank that stops the
    run; the message says what is wrong and what to do, in one line (the CLI prints it
    and exits with 2)."""
