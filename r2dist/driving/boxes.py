"""Oriented boxes ``[x, y, length, width, yaw]`` and their overlap (docs/method.md §5 collision).

``length`` runs along ``yaw``, ``width`` across it; (x, y) is the centre.
Overlap uses the separating-axis theorem: two convex polygons are disjoint
iff their projections onto some edge normal are disjoint, and a rectangle
has two edge normals, so four axes decide. Boxes that only touch overlap.
"""

from __future__ import annotations

import numpy as np


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners [..., 4, 2] of boxes [..., 5], counter-clockwise from front-left."""
    b = np.asarray(boxes, dtype=np.float64)
    c, s = np.cos(b[..., 4]), np.sin(b[..., 4])
    hl, hw = 0.5 * b[..., 2], 0.5 * b[..., 3]
    signs = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    lon = signs[:, 0] * hl[..., None]  # [..., 4] offsets along the heading
    lat = signs[:, 1] * hw[..., None]  # [..., 4] offsets to the left
    x = b[..., 0, None] + lon * c[..., None] - lat * s[..., None]
    y = b[..., 1, None] + lon * s[..., None] + lat * c[..., None]
    return np.stack([x, y], axis=-1)


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether boxes ``a`` and ``b`` (broadcastable [..., 5]) overlap: bool [...].

    With dyaw = yaw_b - yaw_a, c = |cos dyaw|, s = |sin dyaw| and d the centre
    offset, the half-extent of b on a's length axis is hl_b c + hw_b s (and
    so on for the other three axes), so no corners are built.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    ca, sa = np.cos(a[..., 4]), np.sin(a[..., 4])
    cb, sb = np.cos(b[..., 4]), np.sin(b[..., 4])
    c = np.abs(ca * cb + sa * sb)  # |cos(yaw_b - yaw_a)|
    s = np.abs(ca * sb - sa * cb)  # |sin(yaw_b - yaw_a)|
    hla, hwa = 0.5 * a[..., 2], 0.5 * a[..., 3]
    hlb, hwb = 0.5 * b[..., 2], 0.5 * b[..., 3]
    sep = np.abs(dx * ca + dy * sa) > hla + hlb * c + hwb * s
    sep |= np.abs(-dx * sa + dy * ca) > hwa + hlb * s + hwb * c
    sep |= np.abs(dx * cb + dy * sb) > hlb + hla * c + hwa * s
    sep |= np.abs(-dx * sb + dy * cb) > hwb + hla * s + hwa * c
    return ~sep
