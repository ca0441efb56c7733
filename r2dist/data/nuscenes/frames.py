"""Global -> current-ego-frame transforms for nuScenes poses.

nuScenes stores rotations as quaternions ``[w, x, y, z]`` (global from local)
and translations in metres in the global (map) frame, z up. The ego frame is
already x forward, y left, z up (docs/method.md §1), so a global point ``p`` is
``R(q_ego)^T (p - t_ego)`` in the ego frame; we keep its x, y.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from r2dist.driving.kinematics import wrap_angle


def quat_to_matrix(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a quaternion ``[w, x, y, z]`` (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_of(rotation: np.ndarray) -> float:
    """Yaw (about z, positive = left / counter-clockwise) of a rotation matrix."""
    return math.atan2(rotation[1, 0], rotation[0, 0])


class EgoFrame:
    """The ego frame of one pose: maps global positions and rotations into it."""

    def __init__(self, translation: Sequence[float], rotation: Sequence[float]) -> None:
        self.origin = np.asarray(translation, dtype=np.float64)
        self.inv = quat_to_matrix(rotation).T

    def xy(self, translation: Sequence[float]) -> tuple[float, float]:
        """A global point's (x, y) in this frame."""
        local = self.inv @ (np.asarray(translation, dtype=np.float64) - self.origin)
        return float(local[0]), float(local[1])

    def yaw(self, rotation: Sequence[float]) -> float:
        """A global orientation's yaw in this frame, in (-pi, pi]."""
        return float(wrap_angle(yaw_of(self.inv @ quat_to_matrix(rotation))))
