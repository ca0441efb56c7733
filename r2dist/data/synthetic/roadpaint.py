"""Ground geometry of a scene (roads, kerbs, markings) and the navigation panel.

Everything is a world-frame polygon on the ground, listed in drawing order;
``render`` projects them. Only what lies near the ego is emitted.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import ImageDraw

from r2dist.data.synthetic.vehicle import State
from r2dist.data.synthetic.world import (
    CORNER_RADIUS,
    CROSSWALK_HALF,
    LANE_WIDTH,
    ROAD_HALF,
    SIDEWALK,
    STOP_LINE_OFFSET,
    Colour,
    Scene,
)

ASPHALT = (78, 78, 84)
KERB = (172, 172, 166)
WHITE = (238, 238, 238)
YELLOW = (236, 196, 40)
LINE = 0.3  # m: wider than real (0.15 m) so lines survive at 112 px
VIEW = 160.0  # m around the ego that is drawn

Poly = tuple[np.ndarray, Colour]

# Painted lane arrows in lane coordinates (u forward, v left), metres.
_ARROWS = {
    "straight": [
        (0, -0.15),
        (3.2, -0.15),
        (3.2, -0.6),
        (5.0, 0),
        (3.2, 0.6),
        (3.2, 0.15),
        (0, 0.15),
    ],
    "left": [
        (0, -0.15),
        (3.6, -0.15),
        (3.6, 0.9),
        (3.9, 0.9),
        (3.45, 1.5),
        (3.0, 0.9),
        (3.3, 0.9),
        (3.3, 0.15),
        (0, 0.15),
    ],
}
_ARROWS["right"] = [(u, -v) for u, v in _ARROWS["left"]]


def _rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def _fillet(cx: float, cy: float, sx: float, sy: float) -> np.ndarray:
    """Rounded kerb at the corner (cx, cy); (sx, sy) points away from the junction."""
    r = CORNER_RADIUS
    ox, oy = cx + sx * r, cy + sy * r  # the kerb circle's centre
    phi = np.linspace(0.0, math.pi / 2, 10)
    arc = np.c_[ox - sx * r * np.cos(phi), oy - sy * r * np.sin(phi)]
    return np.r_[[[cx, cy]], arc]


def _dashes(
    axis: str, offset: float, lo: float, hi: float, gaps: list[tuple[float, float]]
) -> list[np.ndarray]:
    out = []
    start = math.floor(lo / 9.0) * 9.0
    for a in np.arange(start, hi, 9.0):
        b = a + 3.0
        if any(a < g1 and b > g0 for g0, g1 in gaps):
            continue
        out.append(_line(axis, offset, float(a), float(b)))
    return out


def _line(axis: str, offset: float, a: float, b: float, width: float = LINE) -> np.ndarray:
    if axis == "x":
        return _rect(a, b, offset - width / 2, offset + width / 2)
    return _rect(offset - width / 2, offset + width / 2, a, b)


def _markings(
    axis: str, lo: float, hi: float, gap: tuple[float, float] | None, base: float = 0.0
) -> list[Poly]:
    """Centre line, lane dashes and edge lines of a road along ``axis`` centred on ``base``.

    ``gap`` (a span along the axis) leaves the junction unmarked.
    """
    spans = [(lo, hi)] if gap is None else [(lo, gap[0]), (gap[1], hi)]
    out: list[Poly] = []
    for a, b in spans:
        if b <= a:
            continue
        out.append((_line(axis, base, a, b), YELLOW))
        for edge in (-ROAD_HALF + 0.3, ROAD_HALF - 0.3):
            out.append((_line(axis, base + edge, a, b), WHITE))
    gaps = [] if gap is None else [gap]
    for lane in (-LANE_WIDTH, LANE_WIDTH):
        out += [(d, WHITE) for d in _dashes(axis, base + lane, lo, hi, gaps)]
    return out


def _arrow(kind: str, x: float, y: float) -> np.ndarray:
    shift = {"straight": 0.0, "left": -0.6, "right": 0.6}[kind]
    return np.array([[x + 1.2 * u, y + 1.2 * (v + shift)] for u, v in _ARROWS[kind]])


def ground_polygons(scene: Scene, ego: State) -> list[Poly]:
    lay = scene.layout
    xlo, xhi = ego.x - VIEW, ego.x + VIEW
    ylo, yhi = ego.y - VIEW, ego.y + VIEW
    polys: list[Poly] = []
    for side in (-1.0, 1.0):
        edge = side * ROAD_HALF
        polys.append(
            (
                _rect(
                    xlo, xhi, min(edge, edge + side * SIDEWALK), max(edge, edge + side * SIDEWALK)
                ),
                KERB,
            )
        )
    xc = lay.intersection_x
    if xc is not None:
        polys += [(_rect(xc - ROAD_HALF - SIDEWALK, xc + ROAD_HALF + SIDEWALK, ylo, yhi), KERB)]
    polys.append((_rect(xlo, xhi, -ROAD_HALF, ROAD_HALF), ASPHALT))
    if xc is None:
        polys += _markings("x", xlo, xhi, None)
    else:
        polys.append((_rect(xc - ROAD_HALF, xc + ROAD_HALF, ylo, yhi), ASPHALT))
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                polys.append((_fillet(xc + sx * ROAD_HALF, sy * ROAD_HALF, sx, sy), ASPHALT))
        stop = ROAD_HALF + STOP_LINE_OFFSET
        polys += _markings("x", xlo, xhi, (xc - stop, xc + stop))
        polys += _markings("y", ylo, yhi, (-stop, stop), base=xc)
        polys += [
            (_rect(xc - stop - 0.5, xc - stop, -ROAD_HALF, 0.0), WHITE),
            (_rect(xc + stop, xc + stop + 0.5, 0.0, ROAD_HALF), WHITE),
            (_rect(xc, xc + ROAD_HALF, -stop - 0.5, -stop), WHITE),
            (_rect(xc - ROAD_HALF, xc, stop, stop + 0.5), WHITE),
        ]
        if lay.lane_arrow is not None:
            lane_y = float(scene.path.xy[0, 1])
            for back in (8.0, 28.0):
                polys.append((_arrow(lay.lane_arrow, xc - stop - back, lane_y), WHITE))
    if lay.crosswalk_x is not None:
        x0, x1 = lay.crosswalk_x - CROSSWALK_HALF, lay.crosswalk_x + CROSSWALK_HALF
        for y in np.arange(-ROAD_HALF + 0.25, ROAD_HALF, 1.0):
            polys.append((_rect(x0, x1, float(y), float(y) + 0.5), WHITE))
    return polys


# ----------------------------------------------------------------------------- nav panel

# Route glyphs in panel units (0..1, y down): a polyline ending in an arrow head.
_GLYPHS = {
    ("straight", False): [(0.5, 0.88), (0.5, 0.18)],
    ("left", False): [(0.62, 0.88), (0.62, 0.45), (0.2, 0.45)],
    ("left", True): [(0.66, 0.88), (0.66, 0.62), (0.34, 0.42), (0.34, 0.16)],
}
_GLYPHS[("right", False)] = [(1 - x, y) for x, y in _GLYPHS[("left", False)]]
_GLYPHS[("right", True)] = [(1 - x, y) for x, y in _GLYPHS[("left", True)]]
_GLYPHS[("straight", True)] = _GLYPHS[("straight", False)]


def draw_nav_panel(draw: ImageDraw.ImageDraw, size: int, command: str, lane_change: bool) -> None:
    """The route command as a navigation-display arrow in the top-left corner."""
    side, m = 0.24 * size, 0.02 * size
    draw.rounded_rectangle(
        [m, m, m + side, m + side], radius=0.15 * side, fill=(248, 248, 248), outline=(30, 30, 30)
    )
    pts = [(m + x * side, m + y * side) for x, y in _GLYPHS[(command, lane_change)]]
    width = max(int(0.11 * side), 1)
    draw.line(pts, fill=(20, 70, 210), width=width, joint="curve")
    (x0, y0), (x1, y1) = pts[-2], pts[-1]
    d = math.hypot(x1 - x0, y1 - y0)
    ux, uy = (x1 - x0) / d, (y1 - y0) / d
    head = 0.2 * side
    tip = (x1 + ux * head * 0.6, y1 + uy * head * 0.6)
    left = (x1 - uy * head * 0.8, y1 + ux * head * 0.8)
    right = (x1 + uy * head * 0.8, y1 - ux * head * 0.8)
    draw.polygon([tip, left, right], fill=(20, 70, 210))
