"""Look a recipe string up in a name -> function table (the KL estimator, the loss aggregation, ...)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeVar

T = TypeVar("T")


def select(table: Mapping[str, T], name: str, kind: str) -> T:
    """Look ``name`` up in ``table``; an unknown name is an error listing the valid ones."""
    try:
        return table[name]
    except KeyError:
        valid = ", ".join(sorted(table))
        raise ValueError(f"unknown {kind} {name!r}; valid: {valid}") from None
