"""Steering angle from the nuScenes CAN bus expansion, when it is on disk.

Files: ``DATAROOT/can_bus/<scene>_steeranglefeedback.json`` (100 Hz, ``value``
in radians, positive = left: the devkit README once said right and was
corrected, nuscenes-devkit issue #371) and, as a fallback,
``<scene>_vehicle_monitor.json`` (2 Hz, ``steering`` in degrees, assumed to
share that sign: it is the same steering-wheel sensor). Each file is a JSON
list of messages with ``utime`` in microseconds. Both give the steering-wheel
angle, not the road-wheel angle; the paper's prompts also quote the wheel angle.
The expansion is a separate download and some scenes have none, so a missing
file (or no message near a timestamp) gives ``None``, never an error.
"""

from __future__ import annotations

import bisect
import json
import math
from pathlib import Path

from r2dist.data.nuscenes.tables import NuScenesError

# (file suffix, value key, scale to radians, max |dt| in s to the nearest message)
_SOURCES = (
    ("steeranglefeedback", "value", 1.0, 0.05),
    ("vehicle_monitor", "steering", math.pi / 180.0, 0.5),
)


class _Series:
    def __init__(self, utimes: list[int], values: list[float], max_dt: float) -> None:
        self.utimes, self.values, self.max_us = utimes, values, max_dt * 1e6

    def at(self, utime: int) -> float | None:
        """The value of the message nearest ``utime`` if within the tolerance."""
        i = bisect.bisect_left(self.utimes, utime)
        best = None
        for j in (i - 1, i):
            if 0 <= j < len(self.utimes):
                d = abs(self.utimes[j] - utime)
                if d <= self.max_us and (best is None or d < best[0]):
                    best = (d, self.values[j])
        return None if best is None else best[1]


def _load(path: Path, key: str, scale: float, max_dt: float) -> _Series:
    try:
        msgs = json.loads(path.read_text(encoding="utf-8"))
        pairs = sorted((int(m["utime"]), float(m[key]) * scale) for m in msgs)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise NuScenesError(f"CAN bus file {path}: cannot read {key!r} messages: {e}") from None
    return _Series([u for u, _ in pairs], [v for _, v in pairs], max_dt)


class CanBusSteering:
    """Steering (rad, positive = left) by scene and timestamp; ``None`` where unknown."""

    def __init__(self, dataroot: str | Path) -> None:
        self.can_dir = Path(dataroot) / "can_bus"
        self._cache: dict[str, _Series | None] = {}

    def _series(self, scene: str) -> _Series | None:
        if scene not in self._cache:
            self._cache[scene] = None
            for suffix, key, scale, max_dt in _SOURCES:
                path = self.can_dir / f"{scene}_{suffix}.json"
                if path.is_file():
                    self._cache[scene] = _load(path, key, scale, max_dt)
                    break
        return self._cache[scene]

    def steering(self, scene: str, utime: int) -> float | None:
        series = self._series(scene)
        return None if series is None else series.at(utime)
