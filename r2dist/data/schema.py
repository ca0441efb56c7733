"""The driving sample: one record type shared by every stage.

A dataset on disk is a directory with ``samples.jsonl`` (one JSON object a line)
and ``images/``. Frame: the ego frame at t = 0, x forward, y left; metres,
seconds, radians (docs/method.md §1). ``r2dist.data.io`` reads and validates it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class EgoState:
    """One past (or the current) ego state in the current ego frame."""

    t: float  # seconds, <= 0; the current state has t = 0
    x: float
    y: float
    heading: float  # radians, 0 = +x, positive = left
    speed: float  # m/s, >= 0
    accel: tuple[float, float]  # (ax, ay) m/s^2 in the current ego frame
    steering: float | None  # radians, positive = left; None when unknown

    def to_json(self) -> dict[str, Any]:
        return {
            "t": self.t,
            "x": self.x,
            "y": self.y,
            "heading": self.heading,
            "speed": self.speed,
            "accel": [self.accel[0], self.accel[1]],
            "steering": self.steering,
        }


@dataclass(frozen=True)
class Sample:
    """One driving sample.

    ``future``: [6, 2] waypoints at 0.5 ... 3.0 s.
    ``agents``: 6 lists (one per future step) of boxes [x, y, length, width, yaw].
    ``image``: path relative to the dataset directory.
    """

    id: str
    image: str
    history: tuple[EgoState, ...]
    future: np.ndarray
    agents: tuple[tuple[tuple[float, float, float, float, float], ...], ...]
    cot: str | None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def current(self) -> EgoState:
        return self.history[-1]

    @property
    def speed(self) -> float:
        """Current speed v_0, the reward's initial speed (docs/method.md §4)."""
        return self.history[-1].speed

    def agents_array(self, step: int) -> np.ndarray:
        """Agent boxes of future step ``step`` (0-based) as a [M, 5] array."""
        boxes = self.agents[step]
        return np.asarray(boxes, dtype=np.float64).reshape(len(boxes), 5)

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "image": self.image,
            "history": [s.to_json() for s in self.history],
            "future": [[float(x), float(y)] for x, y in np.asarray(self.future)],
            "agents": [[list(map(float, box)) for box in step] for step in self.agents],
            "cot": self.cot,
            "meta": dict(self.meta),
        }
