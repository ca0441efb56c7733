"""Turn simulated scenes into Samples (ego frame at t = 0) and write datasets.

Sample ``idx`` of a dataset uses its own generator ``default_rng([seed, idx])``
and the kind ``KINDS[idx % len(KINDS)]``, so any sample can be regenerated
alone and a dataset of n >= 12 holds every kind.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from r2dist.data.io import DatasetWriter
from r2dist.data.schema import EgoState, Sample
from r2dist.data.synthetic.planner import find_lead, pedestrian_on_crosswalk
from r2dist.data.synthetic.render import Camera, render
from r2dist.data.synthetic.scenarios import BUILDERS, KINDS, accept
from r2dist.data.synthetic.sim import Trace, simulate
from r2dist.data.synthetic.vehicle import EGO_LENGTH, EGO_WIDTH, FRONT, State
from r2dist.data.synthetic.world import CROSSWALK_HALF, Scene
from r2dist.driving.kinematics import NUM_WAYPOINTS, WAYPOINT_DT
from r2dist.driving.vehicle import EGO_BOX_KEY

GENERATOR_VERSION = 1  # bump when the output for a given seed changes
HISTORY_TIMES = (-2.5, -2.0, -1.5, -1.0, -0.5, 0.0)
AGENT_RANGE = 100.0  # m: agents farther than this at t = 0 are left out
MAX_TRIES = 200
DECIMALS = 4


def _r(v: float) -> float:
    return round(float(v), DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0


class _EgoFrame:
    """World -> the ego frame at t = 0 (x forward, y left)."""

    def __init__(self, e0: State) -> None:
        self.x, self.y, self.yaw = e0.x, e0.y, e0.yaw
        self.c, self.s = math.cos(e0.yaw), math.sin(e0.yaw)

    def point(self, x: float, y: float) -> tuple[float, float]:
        dx, dy = x - self.x, y - self.y
        return self.c * dx + self.s * dy, -self.s * dx + self.c * dy

    def vector(self, x: float, y: float) -> tuple[float, float]:
        return self.c * x + self.s * y, -self.s * x + self.c * y

    def angle(self, yaw: float) -> float:
        return (yaw - self.yaw + math.pi) % (2 * math.pi) - math.pi


def _ego_state(frame: _EgoFrame, t: float, e: State) -> EgoState:
    x, y = frame.point(e.x, e.y)
    lat = e.lateral_accel()
    wx = e.a * math.cos(e.yaw) - lat * math.sin(e.yaw)
    wy = e.a * math.sin(e.yaw) + lat * math.cos(e.yaw)
    ax, ay = frame.vector(wx, wy)
    return EgoState(
        t=t,
        x=_r(x),
        y=_r(y),
        heading=_r(frame.angle(e.yaw)),
        speed=_r(e.v),
        accel=(_r(ax), _r(ay)),
        steering=_r(e.delta),
    )


def cues(scene: Scene, trace: Trace) -> dict[str, Any]:
    """What the t = 0 inputs show, in the keys the prompt builder reads (docs/data.md)."""
    i0 = trace.index(0.0)
    e0, agents = trace.ego[i0], trace.agents[i0]
    light = light_distance = None
    if scene.light is not None and scene.light.stop_x - e0.x > FRONT:
        light, light_distance = scene.light.colour(0.0), _r(scene.light.stop_x - e0.x)
    lead = find_lead(scene, float(trace.s[i0]), agents)
    ped = scene.layout.crosswalk_x is not None and pedestrian_on_crosswalk(scene, agents)
    ped_distance = None
    if ped:
        ped_distance = _r(scene.layout.crosswalk_x - CROSSWALK_HALF - e0.x)
        ped = ped_distance > FRONT
    return {
        "command": scene.command,
        "lane_change": scene.lane_change,
        "light": light,
        "light_distance": light_distance,
        "lead_gap": None if lead is None else _r(lead.gap),
        "lead_speed": None if lead is None else _r(lead.speed),
        "lead_accel": None if lead is None else _r(lead.accel),
        "pedestrian": bool(ped),
        "pedestrian_distance": ped_distance if ped else None,
        "speed_limit": _r(scene.speed_limit),
    }


def to_sample(scene: Scene, trace: Trace, sample_id: str) -> Sample:
    """The Sample of a simulated run: history, future and agents in the t = 0 ego frame."""
    i0 = trace.index(0.0)
    frame = _EgoFrame(trace.ego[i0])
    history = tuple(_ego_state(frame, t, trace.ego[trace.index(t)]) for t in HISTORY_TIMES)
    future_idx = [trace.index(WAYPOINT_DT * k) for k in range(1, NUM_WAYPOINTS + 1)]
    future = np.array(
        [[_r(v) for v in frame.point(trace.ego[i].x, trace.ego[i].y)] for i in future_idx]
    )
    near = [
        j
        for j, st in enumerate(trace.agents[i0])
        if math.hypot(st.x - frame.x, st.y - frame.y) <= AGENT_RANGE
    ]
    agents = []
    for i in future_idx:
        boxes = []
        for j in near:
            spec, st = scene.agents[j], trace.agents[i][j]
            x, y = frame.point(st.x, st.y)
            boxes.append((_r(x), _r(y), _r(spec.length), _r(spec.width), _r(frame.angle(spec.yaw))))
        agents.append(tuple(boxes))
    meta = {
        "source": "synthetic",
        "scenario": scene.kind,
        "cues": cues(scene, trace),
        EGO_BOX_KEY: [EGO_LENGTH, EGO_WIDTH],  # this world's car, for the collision metric
    }
    return Sample(sample_id, f"images/{sample_id}.png", history, future, tuple(agents), None, meta)


def simulate_kind(rng: np.random.Generator, kind: str) -> tuple[Scene, Trace]:
    """Draw scenes of ``kind`` until one is accepted (deterministic in ``rng``)."""
    for _ in range(MAX_TRIES):
        scene = BUILDERS[kind](rng)
        trace = simulate(scene)
        if accept(scene, trace):
            return scene, trace
    raise RuntimeError(f"no accepted {kind} scene in {MAX_TRIES} draws")


def generate_sample(
    rng: np.random.Generator,
    idx: int,
    image_size: int = 112,
    kind: str | None = None,
    id_prefix: str = "syn",
) -> tuple[Sample, Image.Image]:
    """One sample and its image; ``kind`` defaults to ``KINDS[idx % 12]``."""
    kind = kind or KINDS[idx % len(KINDS)]
    scene, trace = simulate_kind(rng, kind)
    sample = to_sample(scene, trace, f"{id_prefix}-{idx:06d}")
    i0 = trace.index(0.0)
    light = None if scene.light is None else scene.light.colour(0.0)
    image = render(scene, trace.ego[i0], trace.agents[i0], light, Camera(size=image_size))
    return sample, image


def generate_dataset(
    out_dir: str | Path, n: int, seed: int, image_size: int = 112, progress: bool = False
) -> Path:
    """Write ``n`` samples to ``out_dir`` (samples.jsonl + images/); returns the directory.

    The same (n, seed, image_size) gives byte-identical files.
    """
    out = Path(out_dir)
    indices: Any = range(n)
    if progress:
        from tqdm import tqdm

        indices = tqdm(indices, desc="synthetic", unit="sample")
    with DatasetWriter(out) as writer:
        for idx in indices:
            rng = np.random.default_rng([seed, idx])
            sample, image = generate_sample(rng, idx, image_size, id_prefix=f"syn{seed}")
            writer.add(sample, image)
    return out
