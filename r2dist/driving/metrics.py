"""Open-loop planning metrics: L2 protocols and collision rates (docs/method.md §5).

Per-sample quantities are ``[B, 6]`` (one column per waypoint, 0.5 ... 3.0 s);
the protocol functions turn their means over samples into the published
numbers. Horizons 1 s, 2 s, 3 s are waypoints 2, 4, 6.

Protocols:

- ``stp3`` (VAD / ST-P3): value at t = mean of the per-step values up to t.
- ``uniad``: the per-step value at t.
- ``autodrive_r2`` (L2 only; the authors' released script): a_1 = d_1,
  a_k = (a_1 + ... + a_{k-1} + d_k) / k, and t = mean(a_1 .. a_t).

All three are linear in the per-step values, so applying them to the mean
over samples equals averaging the per-sample results.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from r2dist.driving.boxes import boxes_overlap
from r2dist.driving.kinematics import NUM_WAYPOINTS, headings
from r2dist.driving.vehicle import NUSCENES_EGO, EgoBox

PROTOCOLS = ("stp3", "uniad", "autodrive_r2")
COLLISION_PROTOCOLS = ("stp3", "uniad")
HORIZONS = (("1s", 2), ("2s", 4), ("3s", 6))  # (label, number of waypoints)

AgentSteps = Sequence[Sequence[Sequence[float]]]  # one sample's agents: 6 lists of boxes


def check_protocols(protocols: Sequence[str]) -> None:
    unknown = [p for p in protocols if p not in PROTOCOLS]
    if unknown:
        raise ValueError(f"unknown protocol {unknown[0]!r}; known: {', '.join(PROTOCOLS)}")


def l2_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per-step Euclidean errors d_k = |p_k - g_k|: [B, 6]."""
    diff = np.asarray(pred, dtype=np.float64) - np.asarray(gt, dtype=np.float64)
    return np.hypot(diff[..., 0], diff[..., 1])


def _autodrive_r2_running(step_values: np.ndarray) -> np.ndarray:
    """a_1 = d_1, a_k = (a_1 + ... + a_{k-1} + d_k) / k (the released script's recursion)."""
    a = np.zeros(NUM_WAYPOINTS)
    for k in range(NUM_WAYPOINTS):
        a[k] = (a[:k].sum() + step_values[k]) / (k + 1)
    return a


def horizon_values(step_values: np.ndarray, protocol: str) -> list[float]:
    """Values at 1 s, 2 s, 3 s from per-step means [6] under ``protocol``."""
    check_protocols([protocol])
    d = np.asarray(step_values, dtype=np.float64)
    if protocol == "uniad":
        return [float(d[n - 1]) for _, n in HORIZONS]
    if protocol == "autodrive_r2":
        d = _autodrive_r2_running(d)
    return [float(d[:n].mean()) for _, n in HORIZONS]


def l2_by_protocol(step_means: np.ndarray, protocol: str) -> dict[str, float]:
    """``l2_1s``, ``l2_2s``, ``l2_3s``, ``l2_avg`` (metres) from per-step mean errors [6]."""
    values = horizon_values(step_means, protocol)
    out = {f"l2_{label}": v for (label, _), v in zip(HORIZONS, values, strict=True)}
    out["l2_avg"] = float(np.mean(values))
    return out


def collision_by_protocol(step_rates: np.ndarray, protocol: str) -> dict[str, float]:
    """``collision_1s`` ... ``collision_avg`` (percent) from per-step rates [6] in percent."""
    if protocol not in COLLISION_PROTOCOLS:
        raise ValueError(f"protocol {protocol!r} has no collision metric")
    values = horizon_values(step_rates, protocol)
    out = {f"collision_{label}": v for (label, _), v in zip(HORIZONS, values, strict=True)}
    out["collision_avg"] = float(np.mean(values))
    return out


@dataclass(frozen=True)
class AgentBoxes:
    """Every agent box of a batch, flattened: row (sample), step and box [M, 5]."""

    rows: np.ndarray  # [M] int
    steps: np.ndarray  # [M] int, 0-based future step
    boxes: np.ndarray  # [M, 5] x, y, length, width, yaw

    @classmethod
    def from_samples(cls, agents: Sequence[AgentSteps]) -> AgentBoxes:
        """From per-sample agents (e.g. ``Sample.agents``): 6 lists of boxes each."""
        rows, steps, boxes = [], [], []
        for i, per_step in enumerate(agents):
            if len(per_step) != NUM_WAYPOINTS:
                raise ValueError(
                    f"row {i}: expected {NUM_WAYPOINTS} agent steps, got {len(per_step)}"
                )
            for k, step in enumerate(per_step):
                rows += [i] * len(step)
                steps += [k] * len(step)
                boxes += [list(b) for b in step]
        return cls(
            np.asarray(rows, dtype=np.int64),
            np.asarray(steps, dtype=np.int64),
            np.asarray(boxes, dtype=np.float64).reshape(-1, 5),
        )


def ego_boxes(traj: np.ndarray, eps: float, ego: EgoBox = NUSCENES_EGO) -> np.ndarray:
    """Ego boxes [B, 6, 5] centred on each waypoint, yawed along the segment ending there."""
    traj = np.asarray(traj, dtype=np.float64)
    yaw = headings(traj, eps)
    size = np.broadcast_to([ego.length, ego.width], yaw.shape + (2,))
    return np.concatenate([traj, size, yaw[..., None]], axis=-1)


def collision_flags(
    traj: np.ndarray,
    agents: AgentBoxes,
    eps: float,
    ego: EgoBox = NUSCENES_EGO,
) -> np.ndarray:
    """Whether the ego box at step k overlaps any agent box of step k: bool [B, 6].

    ``traj`` [B, 6, 2] must be finite (zero-fill invalid rows and mask after).
    """
    flags = np.zeros(np.shape(traj)[:2], dtype=bool)
    if agents.rows.size:
        boxes = ego_boxes(traj, eps, ego)[agents.rows, agents.steps]
        hit = boxes_overlap(boxes, agents.boxes)
        flags[agents.rows[hit], agents.steps[hit]] = True
    return flags
