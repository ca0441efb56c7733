"""The static world and scripted agents of one synthetic scene.

World frame: the main road runs along +x with its centre line at y = 0;
right-hand traffic, so the ego's direction uses the lanes at y < 0. Every
agent's behaviour is scripted by events at t <= 0, so nothing after t = 0
can surprise a model that sees the t = 0 scene (see docs/data.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from r2dist.data.synthetic.geometry import Path

LANE_WIDTH = 3.5
ROAD_HALF = 2 * LANE_WIDTH  # two lanes each way
SIDEWALK = 2.5  # sidewalk width beyond the kerb
INNER_LANE = -0.5 * LANE_WIDTH  # ego-direction lane next to the centre line
OUTER_LANE = -1.5 * LANE_WIDTH  # ego-direction kerb-side lane
OPP_INNER, OPP_OUTER = -INNER_LANE, -OUTER_LANE
STOP_LINE_OFFSET = 1.5  # stop line this far before the intersection box
CORNER_RADIUS = 8.0  # kerb fillet at intersection corners
CROSSWALK_HALF = 2.0  # crosswalk stripes span x_cw +- this
LIGHT_HEIGHT = 5.0
T_START = -4.5  # simulation start: 2 s of warm-up before the recorded history
T_END = 3.0
DT = 0.05

Colour = tuple[int, int, int]


@dataclass(frozen=True)
class Motion:
    """Straight-line motion: speed ``v0`` at T_START, then accelerations switched by events.

    Each event ``(t, accel, v_target)`` applies ``accel`` from time ``t`` until
    the speed reaches ``v_target``; all event times are <= 0.
    """

    v0: float
    events: tuple[tuple[float, float, float], ...] = ()

    def accel(self, t: float, v: float) -> float:
        current = None
        for ev in self.events:
            if ev[0] <= t + 1e-9:
                current = ev
        if current is None:
            return 0.0
        _, a, target = current
        return a if (a > 0 and v < target) or (a < 0 and v > target) else 0.0


@dataclass(frozen=True)
class Agent:
    """A vehicle or pedestrian moving along ``yaw`` from (x0, y0) at T_START."""

    kind: str  # "vehicle" | "pedestrian"
    x0: float
    y0: float
    yaw: float
    length: float
    width: float
    height: float
    motion: Motion
    colour: Colour


@dataclass
class AgentState:
    x: float
    y: float
    v: float
    a: float


@dataclass(frozen=True)
class Light:
    """A traffic light controlling the ego's approach at stop line ``stop_x``."""

    stop_x: float
    phases: tuple[tuple[float, str], ...]  # (from time, colour), times ascending, <= 0

    def colour(self, t: float) -> str:
        colour = self.phases[0][1]
        for t0, c in self.phases:
            if t0 <= t + 1e-9:
                colour = c
        return colour


@dataclass(frozen=True)
class Layout:
    """Static road features (rendered; the planner reads stop lines from here)."""

    intersection_x: float | None = None  # centre of the crossing road
    crosswalk_x: float | None = None  # centre of a mid-block crosswalk
    lane_arrow: str | None = None  # painted arrow in the ego lane: left | right | straight


@dataclass
class Scene:
    """Everything the simulator needs; ``cues`` are filled from the t = 0 state."""

    kind: str
    layout: Layout
    light: Light | None
    path: Path  # the ego's reference path (rear-axle centre)
    ego_v0: float
    speed_limit: float
    command: str  # left | right | straight
    lane_change: bool = False
    ego_hold_until: float | None = None  # ego held at rest until this time (<= 0)
    agents: list[Agent] = field(default_factory=list)

    def __post_init__(self) -> None:
        times = [t for a in self.agents for t, _, _ in a.motion.events]
        if self.light is not None:
            times += [t for t, _ in self.light.phases[1:]]
        if self.ego_hold_until is not None:
            times.append(self.ego_hold_until)
        if any(t > 1e-9 for t in times):
            raise ValueError(f"{self.kind}: an event after t = 0 would be hidden from the model")


def on_crosswalk(layout: Layout, x: float, y: float) -> bool:
    """A pedestrian inside the road on the crosswalk: the ego must yield."""
    if layout.crosswalk_x is None:
        return False
    return abs(x - layout.crosswalk_x) <= CROSSWALK_HALF + 0.5 and abs(y) <= ROAD_HALF
