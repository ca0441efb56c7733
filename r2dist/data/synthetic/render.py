"""Chase-view rendering of a scene at t = 0 with a pinhole camera and PIL.

The camera sits behind and above the ego, looking down the road, so lanes,
the stop line, vehicles, pedestrians and the traffic light are all in view.
Small things a model must read (the light's lamps, brake lights, pedestrians)
are drawn no smaller than a few pixels, and a navigation panel in the top-left
corner shows the route command as an arrow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

from r2dist.data.synthetic import roadpaint
from r2dist.data.synthetic.vehicle import EGO_LENGTH, EGO_WIDTH, FRONT, State
from r2dist.data.synthetic.world import LIGHT_HEIGHT, ROAD_HALF, AgentState, Colour, Scene

SKY = (150, 190, 230)
GRASS = (90, 135, 70)
EGO_COLOUR = (245, 245, 250)
LAMP_ON = {"red": (255, 35, 25), "yellow": (255, 200, 0), "green": (30, 235, 90)}
LAMP_OFF = (55, 55, 55)
BRAKE = (255, 20, 20)
NEAR = 0.5  # m: geometry closer to the camera is clipped


@dataclass(frozen=True)
class Camera:
    """Chase camera relative to the ego's rear axle; angles in radians."""

    size: int = 112
    back: float = 12.0  # m behind the rear axle
    height: float = 10.0  # m above the ground
    pitch: float = math.radians(24.0)  # down from horizontal
    fov: float = math.radians(64.0)  # horizontal = vertical (square image)
    supersample: int = 2  # draw at size * supersample, then downsample


class _Projector:
    def __init__(self, cam: Camera, ego: State) -> None:
        self.w = cam.size * cam.supersample
        self.f = 0.5 * self.w / math.tan(0.5 * cam.fov)
        c, s = math.cos(ego.yaw), math.sin(ego.yaw)
        cp, sp = math.cos(cam.pitch), math.sin(cam.pitch)
        self.pos = np.array([ego.x - cam.back * c, ego.y - cam.back * s, cam.height])
        fwd = np.array([c * cp, s * cp, -sp])
        right = np.array([s, -c, 0.0])
        up = np.cross(right, fwd)
        self.rot = np.stack([right, up, fwd])  # world -> camera (x right, y up, z depth)

    def camera(self, pts: np.ndarray) -> np.ndarray:
        """[N, 3] world points -> camera coordinates."""
        return (pts - self.pos) @ self.rot.T

    def pixels(self, cam_pts: np.ndarray) -> list[tuple[float, float]]:
        z = cam_pts[:, 2]
        u = 0.5 * self.w + self.f * cam_pts[:, 0] / z
        v = 0.5 * self.w - self.f * cam_pts[:, 1] / z
        return list(zip(u.tolist(), v.tolist(), strict=True))

    def ground(self, xy: np.ndarray) -> list[tuple[float, float]] | None:
        """Project a ground polygon, clipped to the near plane; None when not visible."""
        pts = np.c_[xy, np.zeros(len(xy))]
        clipped = _clip_near(self.camera(pts))
        return self.pixels(clipped) if len(clipped) >= 3 else None

    def point(self, xyz: tuple[float, float, float]) -> tuple[float, float, float] | None:
        """(u, v, depth) of a world point, None behind the camera."""
        p = self.camera(np.array([xyz]))[0]
        if p[2] < NEAR:
            return None
        ((u, v),) = self.pixels(p[None])
        return u, v, float(p[2])


def _clip_near(poly: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-space polygon to depth >= NEAR."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= NEAR, b[2] >= NEAR
        if ina:
            out.append(a)
        if ina != inb:
            t = (NEAR - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def _box_corners(
    x: float, y: float, yaw: float, length: float, width: float, height: float
) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array(
        [[sx * length / 2, sy * width / 2] for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    )
    xy = np.c_[x + local[:, 0] * c - local[:, 1] * s, y + local[:, 0] * s + local[:, 1] * c]
    return np.r_[np.c_[xy, np.zeros(4)], np.c_[xy, np.full(4, height)]]


def _hull(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Convex hull (monotone chain) of projected box corners: the box's silhouette."""
    pts = sorted(set(points))
    if len(pts) < 3:
        return pts

    def cross(o, a, b) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    upper: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def _shade(colour: Colour, k: float) -> Colour:
    return tuple(min(255, int(c * k)) for c in colour)  # type: ignore[return-value]


def _draw_box(
    draw: ImageDraw.ImageDraw, proj: _Projector, corners: np.ndarray, colour: Colour
) -> None:
    cam = proj.camera(corners)
    if (cam[:, 2] < NEAR).any():
        return
    px = proj.pixels(cam)
    draw.polygon(_hull(px), fill=_shade(colour, 0.62), outline=_shade(colour, 0.35))
    draw.polygon(px[4:], fill=colour)


def _draw_vehicle(
    draw, proj: _Projector, x, y, yaw, length, width, height, colour, braking: bool
) -> None:
    _draw_box(draw, proj, _box_corners(x, y, yaw, length, width, height), colour)
    if not braking:
        return
    c, s = math.cos(yaw), math.sin(yaw)
    rear = np.array([x - c * length / 2, y - s * length / 2])
    to_cam = proj.pos[:2] - rear
    if to_cam @ np.array([-c, -s]) <= 0:  # rear face turned away from the camera
        return
    r = max(1.2 * proj.w / 224, 0.01 * proj.w)
    for side in (1.0, -1.0):
        lamp = (rear[0] - s * side * width * 0.38, rear[1] + c * side * width * 0.38, 0.75 * height)
        p = proj.point(lamp)
        if p is not None:
            draw.ellipse([p[0] - r, p[1] - r, p[0] + r, p[1] + r], fill=BRAKE)


def _draw_pedestrian(
    draw, proj: _Projector, st: AgentState, yaw: float, height: float, colour: Colour
) -> None:
    foot, head = proj.point((st.x, st.y, 0.0)), proj.point((st.x, st.y, height))
    if foot is None or head is None:
        return
    w = max(0.045 * proj.w * 8.0 / foot[2], 0.018 * proj.w)  # never thinner than ~2 px
    top, bottom = min(head[1], foot[1]), max(head[1], foot[1])
    draw.rounded_rectangle(
        [foot[0] - w / 2, top, foot[0] + w / 2, bottom], radius=w / 3, fill=colour
    )
    draw.ellipse(
        [head[0] - w / 2, head[1] - w * 0.9, head[0] + w / 2, head[1] + 0.1 * w],
        fill=(235, 200, 170),
    )


def _draw_light(draw, proj: _Projector, x: float, y: float, colour: str) -> None:
    base, top = (
        proj.point((x, -ROAD_HALF - 0.8, 0.0)),
        proj.point((x, -ROAD_HALF - 0.8, LIGHT_HEIGHT + 1.0)),
    )
    arm_end = proj.point((x, y, LIGHT_HEIGHT + 1.0))
    centre = proj.point((x, y, LIGHT_HEIGHT))
    if base is None or top is None or arm_end is None or centre is None:
        return
    pole = max(1.0, proj.w / 112)
    draw.line([base[:2], top[:2]], fill=(70, 70, 70), width=int(pole))
    draw.line([top[:2], arm_end[:2]], fill=(70, 70, 70), width=int(pole))
    # Stylised: 3x the real 0.4 x 1.1 m housing, and never under 14% of the image height.
    h = max(3.3 * proj.f / centre[2], 0.14 * proj.w)
    w = 0.4 * h
    u, v = centre[0], centre[1]
    draw.rectangle(
        [u - w / 2, v - h / 2, u + w / 2, v + h / 2], fill=(20, 20, 20), outline=(200, 200, 200)
    )
    r = 0.36 * w
    for k, name in enumerate(("red", "yellow", "green")):
        cv = v - h / 2 + h * (k + 0.5) / 3
        fill = LAMP_ON[name] if name == colour else LAMP_OFF
        draw.ellipse([u - r, cv - r, u + r, cv + r], fill=fill)


def render(
    scene: Scene, ego: State, agents: list[AgentState], light: str | None, cam: Camera | None = None
) -> Image.Image:
    """The chase-view image of ``scene`` with the ego at ``ego``; ``light`` is its colour now."""
    cam = cam or Camera()
    proj = _Projector(cam, ego)
    img = Image.new("RGB", (proj.w, proj.w), GRASS)
    draw = ImageDraw.Draw(img)
    horizon = 0.5 * proj.w - proj.f * math.tan(cam.pitch)
    if horizon > 0:
        draw.rectangle([0, 0, proj.w, horizon], fill=SKY)
    for poly, colour in roadpaint.ground_polygons(scene, ego):
        px = proj.ground(poly)
        if px is not None:
            draw.polygon(px, fill=colour)
    _draw_objects(draw, proj, scene, ego, agents, light)
    roadpaint.draw_nav_panel(draw, proj.w, scene.command, scene.lane_change)
    if cam.supersample > 1:
        img = img.resize((cam.size, cam.size), Image.Resampling.BOX)
    return img


def _draw_objects(
    draw, proj: _Projector, scene: Scene, ego: State, agents: list[AgentState], light: str | None
) -> None:
    """Vehicles, pedestrians, the light and the ego, far to near (painter's order)."""
    items = []
    for spec, st in zip(scene.agents, agents, strict=True):
        depth = proj.camera(np.array([[st.x, st.y, 0.0]]))[0, 2]
        items.append((depth, "agent", (spec, st)))
    off = FRONT - EGO_LENGTH / 2
    ex, ey = ego.x + off * math.cos(ego.yaw), ego.y + off * math.sin(ego.yaw)
    items.append((proj.camera(np.array([[ex, ey, 0.0]]))[0, 2], "ego", (ex, ey)))
    if scene.light is not None:
        lx = scene.layout.intersection_x + ROAD_HALF + 1.0  # far side of the crossing
        items.append((proj.camera(np.array([[lx, 0.0, 0.0]]))[0, 2], "light", lx))
    for _, what, data in sorted(items, key=lambda it: -it[0]):
        if what == "agent":
            spec, st = data
            if spec.kind == "pedestrian":
                _draw_pedestrian(draw, proj, st, spec.yaw, spec.height, spec.colour)
            else:
                braking = st.a < -0.5 or st.v < 0.1
                _draw_vehicle(
                    draw,
                    proj,
                    st.x,
                    st.y,
                    spec.yaw,
                    spec.length,
                    spec.width,
                    spec.height,
                    spec.colour,
                    braking,
                )
        elif what == "ego":
            _draw_vehicle(
                draw,
                proj,
                data[0],
                data[1],
                ego.yaw,
                EGO_LENGTH,
                EGO_WIDTH,
                1.5,
                EGO_COLOUR,
                ego.a < -0.5,
            )
        elif light is not None:
            _draw_light(draw, proj, data, -0.5 * ROAD_HALF, light)
