"""Reference paths: polylines with arc length, heading and curvature.

The ego follows a path (its lane centre, a turn arc or a lane-change curve);
the planner measures gaps and stop distances along it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from r2dist.driving.kinematics import wrap_angle

SPACING = 0.5  # m between path vertices


@dataclass(frozen=True)
class Path:
    """A polyline in the world frame. Build it with ``Path.from_points``."""

    xy: np.ndarray  # [N, 2]
    s: np.ndarray  # [N] arc length from the first vertex
    heading: np.ndarray  # [N] direction of travel
    curvature: np.ndarray  # [N] 1/m, positive = turning left

    @staticmethod
    def from_points(points: np.ndarray) -> Path:
        xy = np.asarray(points, dtype=np.float64)
        keep = np.r_[True, np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-6]
        xy = xy[keep]
        seg = np.diff(xy, axis=0)
        s = np.r_[0.0, np.cumsum(np.linalg.norm(seg, axis=1))]
        seg_heading = np.arctan2(seg[:, 1], seg[:, 0])
        heading = np.r_[seg_heading, seg_heading[-1]]
        curvature = np.zeros(len(xy))
        dh = wrap_angle(np.diff(seg_heading))  # turn at interior vertices
        ds = 0.5 * (s[2:] - s[:-2])
        curvature[1:-1] = dh / ds
        return Path(xy=xy, s=s, heading=heading, curvature=curvature)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @cached_property
    def _pts(self) -> tuple[list[list[float]], list[float]]:
        return self.xy.tolist(), self.s.tolist()

    def project(
        self, x: float, y: float, s_lo: float = -np.inf, s_hi: float = np.inf
    ) -> tuple[float, float]:
        """(arc length, signed lateral offset, + = left) of the nearest path point.

        ``s_lo`` / ``s_hi`` restrict the search to a stretch of the path (speed).
        """
        s, lat = self.project_many([x], [y], s_lo, s_hi)
        return s[0], lat[0]

    def project_many(
        self, xs: list[float], ys: list[float], s_lo: float = -np.inf, s_hi: float = np.inf
    ) -> tuple[list[float], list[float]]:
        """``project`` for many points: one vectorised nearest-vertex search, then a refine."""
        lo, hi = np.searchsorted(self.s, [s_lo, s_hi])
        lo, hi = max(int(lo) - 1, 0), min(int(hi) + 1, len(self.s))
        win = self.xy[lo:hi]
        d2 = (win[None, :, 0] - np.asarray(xs)[:, None]) ** 2 + (
            win[None, :, 1] - np.asarray(ys)[:, None]
        ) ** 2
        nearest = (lo + np.argmin(d2, axis=1)).tolist()
        pts, arc = self._pts
        out_s, out_lat = [], []
        for x, y, i in zip(xs, ys, nearest, strict=True):
            best = (math.inf, 0.0, 0.0)
            for j in (i - 1, i):  # the two segments around the nearest vertex
                if j < 0 or j + 1 >= len(pts):
                    continue
                (ax, ay), (bx, by) = pts[j], pts[j + 1]
                dx, dy = bx - ax, by - ay
                u = min(max(((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy), 0.0), 1.0)
                ex, ey = x - ax - u * dx, y - ay - u * dy
                dist = math.hypot(ex, ey)
                if dist < best[0]:
                    best = (
                        dist,
                        arc[j] + u * (arc[j + 1] - arc[j]),
                        math.copysign(dist, dx * ey - dy * ex),
                    )
            out_s.append(best[1])
            out_lat.append(best[2])
        return out_s, out_lat

    def point_at(self, s: float) -> tuple[float, float]:
        s = min(max(s, 0.0), self.length)
        return float(np.interp(s, self.s, self.xy[:, 0])), float(
            np.interp(s, self.s, self.xy[:, 1])
        )

    def heading_at(self, s: float) -> float:
        i = int(np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 1))
        return float(self.heading[i])


def straight(x0: float, y0: float, heading: float, length: float) -> np.ndarray:
    n = max(int(round(length / SPACING)), 1)
    d = np.linspace(0.0, length, n + 1)
    return np.c_[x0 + d * math.cos(heading), y0 + d * math.sin(heading)]


def arc(x0: float, y0: float, heading: float, radius: float, angle: float) -> np.ndarray:
    """Arc from (x0, y0) at ``heading``; ``angle`` > 0 turns left, < 0 right."""
    side = math.copysign(1.0, angle)
    cx = x0 - side * radius * math.sin(heading)
    cy = y0 + side * radius * math.cos(heading)
    n = max(int(math.ceil(abs(angle) * radius / SPACING)), 2)
    phi = heading - side * math.pi / 2 + np.linspace(0.0, angle, n + 1)
    return np.c_[cx + radius * np.cos(phi), cy + radius * np.sin(phi)]


def lane_path(y: float, x_from: float, x_to: float) -> Path:
    """A straight lane centre along +x."""
    return Path.from_points(straight(x_from, y, 0.0, x_to - x_from))


def turn_path(
    y: float, x_from: float, x_arc: float, radius: float, left: bool, after: float = 150.0
) -> Path:
    """Straight along +x to ``x_arc``, a 90 degree arc, then straight."""
    a = straight(x_from, y, 0.0, x_arc - x_from)
    angle = math.pi / 2 if left else -math.pi / 2
    b = arc(x_arc, y, 0.0, radius, angle)
    c = straight(b[-1, 0], b[-1, 1], angle, after)
    return Path.from_points(np.vstack([a, b[1:], c[1:]]))


def lane_change_path(
    y0: float, y1: float, x_from: float, x_start: float, length: float, after: float = 200.0
) -> Path:
    """Straight, then a minimum-jerk (quintic) lateral move over ``length`` metres."""
    a = straight(x_from, y0, 0.0, x_start - x_from)
    u = np.linspace(0.0, 1.0, max(int(round(length / SPACING)), 2) + 1)
    blend = 10 * u**3 - 15 * u**4 + 6 * u**5
    b = np.c_[x_start + u * length, y0 + (y1 - y0) * blend]
    c = straight(x_start + length, y1, 0.0, after)
    return Path.from_points(np.vstack([a, b[1:], c[1:]]))
