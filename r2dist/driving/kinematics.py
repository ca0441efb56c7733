"""Trajectory kinematics from waypoints, batch-first numpy (docs/method.md §4, §5).

A trajectory is ``[B, N, 2]`` waypoints p_1..p_N in the ego frame at t = 0
(x forward, y left); p_0 = (0, 0) is implied and never stored. Segment k runs
from p_{k-1} to p_k, so every per-segment quantity here is ``[B, N]`` with
index k-1 holding segment k. Inputs must be finite: callers zero-fill invalid
rows and mask the results.
"""

from __future__ import annotations

import numpy as np

# The trajectory every stage speaks: N future waypoints, dt apart (0.5 ... 3.0 s). Driving
# owns them: ``r2dist.data`` imports them from here, never the other way round.
NUM_WAYPOINTS = 6
WAYPOINT_DT = 0.5  # seconds between future waypoints

_TWO_PI = 2.0 * np.pi


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi].

    ``a - 2 pi round(a / 2 pi)`` is exact for the |a| < 4 pi this module
    produces (like ``math.remainder``), so an angle just past pi wraps to just
    above -pi rather than rounding onto the boundary.
    """
    a = np.asarray(a, dtype=np.float64)
    w = a - _TWO_PI * np.round(a / _TWO_PI)
    return np.where(w <= -np.pi, w + _TWO_PI, np.where(w > np.pi, w - _TWO_PI, w))


def segments(traj: np.ndarray) -> np.ndarray:
    """Segment vectors p_k - p_{k-1} with p_0 = origin: [B, N, 2]."""
    traj = np.asarray(traj, dtype=np.float64)
    return np.diff(traj, axis=-2, prepend=np.zeros_like(traj[..., :1, :]))


def step_lengths(traj: np.ndarray) -> np.ndarray:
    """Segment lengths |p_k - p_{k-1}|: [B, N]."""
    seg = segments(traj)
    return np.hypot(seg[..., 0], seg[..., 1])


def speeds(traj: np.ndarray, dt: float = WAYPOINT_DT) -> np.ndarray:
    """Segment speeds v_k = |p_k - p_{k-1}| / dt: [B, N]."""
    return step_lengths(traj) / dt


def _carry_forward(values: np.ndarray, keep: np.ndarray, initial: float) -> np.ndarray:
    """Replace values where ``keep`` is False by the last kept value (or ``initial``).

    Vectorised forward fill: index 0 of an extended array holds ``initial``
    and is always kept; a running maximum of kept indices picks the source.
    """
    b, n = values.shape
    ext = np.concatenate([np.full((b, 1), initial), values], axis=1)
    idx = np.where(np.concatenate([np.ones((b, 1), bool), keep], axis=1), np.arange(n + 1), 0)
    np.maximum.accumulate(idx, axis=1, out=idx)
    return np.take_along_axis(ext, idx, axis=1)[:, 1:]


def headings(traj: np.ndarray, eps: float) -> np.ndarray:
    """Segment headings theta_k = atan2(dy_k, dx_k): [B, N].

    theta_0 = 0 (the ego frame); a segment shorter than ``eps`` (a stopped
    car, whose direction is rounding noise) carries the previous heading.
    """
    seg = segments(traj)
    raw = np.arctan2(seg[..., 1], seg[..., 0])
    keep = np.hypot(seg[..., 0], seg[..., 1]) >= eps
    return _carry_forward(raw, keep, 0.0)


def heading_changes(traj: np.ndarray, eps: float) -> np.ndarray:
    """wrap(theta_k - theta_{k-1}) with theta_0 = 0: [B, N]."""
    th = headings(traj, eps)
    return wrap_angle(np.diff(th, axis=1, prepend=np.zeros_like(th[:, :1])))


def bicycle_steering(traj: np.ndarray, wheelbase: float, eps: float) -> np.ndarray:
    """Bicycle-model steering delta_k = atan(L * kappa_k): [B, N] (docs/method.md §4 option).

    kappa_k is the curvature at the vertex where segment k starts
    (``vertex_curvature``): the first heading change is measured from the
    initial tangent (heading 0) over half the first segment. Why: the first
    chord of an arc leaves the tangent at half the arc's turn, so dividing
    that angle by the whole first segment (atan(L dtheta_1 / ds_1)) gave a
    constant-radius turn half its steering at the first step. Segments
    shorter than ``eps`` carry the previous steering (delta_0 = 0, straight):
    a stopped car keeps its wheel angle.
    """
    keep = step_lengths(traj) >= eps
    delta = np.arctan(wheelbase * vertex_curvature(traj, eps))
    return _carry_forward(delta, keep, 0.0)


def vertex_curvature(traj: np.ndarray, eps: float) -> np.ndarray:
    """Signed curvature at vertices p_0..p_{N-1}: [B, N] (1/m).

    kappa_k = dtheta_k / ((ds_{k-1} + ds_k) / 2) with ds_0 = 0. Why this
    form: on a circle, chords of length s spanning an arc angle phi turn by
    phi from one to the next, and the first leaves the initial tangent
    (heading 0) at phi / 2, so every vertex, the first included, gets the
    same kappa = phi / s, which is 1 / R to a relative (phi / 2)^2 / 6.
    """
    ds = step_lengths(traj)
    prev = np.concatenate([np.zeros_like(ds[:, :1]), ds[:, :-1]], axis=1)
    arc = 0.5 * (prev + ds)
    keep = ds >= eps  # a carried heading has dtheta = 0 already; this keeps arc > 0
    return np.where(keep, heading_changes(traj, eps) / np.where(keep, arc, 1.0), 0.0)


def vertex_speeds(traj: np.ndarray, v0: np.ndarray, dt: float = WAYPOINT_DT) -> np.ndarray:
    """Speed at vertices p_0..p_{N-1}: mean of the adjacent segment speeds (v_0 given): [B, N]."""
    v = speeds(traj, dt)
    prev = np.concatenate([np.asarray(v0, dtype=np.float64).reshape(-1, 1), v[:, :-1]], axis=1)
    return 0.5 * (prev + v)


def lateral_accel(
    traj: np.ndarray, v0: np.ndarray, eps: float, dt: float = WAYPOINT_DT
) -> np.ndarray:
    """|a_lat| = v^2 * |kappa| at vertices p_0..p_{N-1}: [B, N] (m/s^2)."""
    return vertex_speeds(traj, v0, dt) ** 2 * np.abs(vertex_curvature(traj, eps))


def longitudinal_accel(traj: np.ndarray, v0: np.ndarray, dt: float = WAYPOINT_DT) -> np.ndarray:
    """Longitudinal acceleration [B, N] from segment speeds and v_0 (m/s^2).

    v_k is the mean speed over segment k, i.e. the speed at t = (k - 1/2) dt,
    while v_0 is the speed at t = 0. So a_1 = (v_1 - v_0) / (dt / 2) sits at
    t = dt / 4 and a_k = (v_k - v_{k-1}) / dt at t = (k - 1) dt. Dividing a_1
    by dt instead would halve it and invent jerk for a car braking evenly.
    """
    v = speeds(traj, dt)
    v0 = np.asarray(v0, dtype=np.float64).reshape(-1, 1)
    first = (v[:, :1] - v0) / (0.5 * dt)
    return np.concatenate([first, np.diff(v, axis=1) / dt], axis=1)


def jerk(traj: np.ndarray, v0: np.ndarray, dt: float = WAYPOINT_DT) -> np.ndarray:
    """Longitudinal jerk between consecutive accelerations: [B, N - 1] (m/s^3).

    The accelerations sit at t = dt/4, dt, 2 dt, ... (see longitudinal_accel),
    so the first gap is 3 dt / 4 and the rest are dt.
    """
    a = longitudinal_accel(traj, v0, dt)
    gaps = np.full(a.shape[1] - 1, dt)
    gaps[0] = 0.75 * dt
    return np.diff(a, axis=1) / gaps
