"""Agents that populate a scene: cars, queues, flowing traffic, walkers."""

from __future__ import annotations

import math

import numpy as np

from r2dist.data.synthetic.world import (
    LANE_WIDTH,
    ROAD_HALF,
    SIDEWALK,
    STOP_LINE_OFFSET,
    Agent,
    Motion,
)

CAR_COLOURS = (
    (200, 40, 40),
    (40, 80, 190),
    (30, 30, 35),
    (150, 150, 155),
    (230, 230, 225),
    (200, 150, 40),
    (60, 130, 70),
    (120, 60, 140),
)
PED_COLOURS = ((255, 120, 0), (255, 60, 170), (0, 200, 220))


def car(rng: np.random.Generator, x: float, y: float, yaw: float, motion: Motion) -> Agent:
    """A car, or now and then a van or a small truck."""
    if rng.random() < 0.15:
        length, width, height = rng.uniform(6.0, 9.0), rng.uniform(2.2, 2.5), rng.uniform(2.4, 3.2)
    else:
        length, width, height = (
            rng.uniform(4.1, 5.0),
            rng.uniform(1.75, 1.95),
            rng.uniform(1.4, 1.7),
        )
    colour = CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))]
    return Agent("vehicle", x, y, yaw, float(length), float(width), float(height), motion, colour)


def pedestrian(rng: np.random.Generator, x: float, y: float, yaw: float, motion: Motion) -> Agent:
    colour = PED_COLOURS[int(rng.integers(len(PED_COLOURS)))]
    return Agent("pedestrian", x, y, yaw, 0.6, 0.6, float(rng.uniform(1.6, 1.9)), motion, colour)


def queue(
    rng: np.random.Generator, x: float, y: float, yaw: float, n: int, motion: Motion | None = None
) -> list[Agent]:
    """``n`` vehicles waiting behind a stop line whose centre point is (x, y), facing ``yaw``."""
    out: list[Agent] = []
    back = float(rng.uniform(0.5, 1.5))  # line to the first front bumper
    for _ in range(n):
        a = car(rng, 0.0, 0.0, yaw, motion or Motion(0.0))
        d = back + a.length / 2
        out.append(
            Agent(
                a.kind,
                x - d * math.cos(yaw),
                y - d * math.sin(yaw),
                yaw,
                a.length,
                a.width,
                a.height,
                a.motion,
                a.colour,
            )
        )
        back += a.length + float(rng.uniform(2.0, 3.5))
    return out


def flow(
    rng: np.random.Generator, x: float, y: float, yaw: float, speed: float, span: float, n: int
) -> list[Agent]:
    """Up to ``n`` vehicles at constant ``speed`` in a lane through (x, y), spread over ``span`` m."""
    out: list[Agent] = []
    offsets = np.sort(rng.uniform(-span / 2, span / 2, size=n))
    last = -math.inf
    for d in offsets:
        if d - last < 14.0 + speed:  # keep a plausible headway
            continue
        last = d
        v = float(speed * rng.uniform(0.9, 1.0))
        out.append(car(rng, x + d * math.cos(yaw), y + d * math.sin(yaw), yaw, Motion(v)))
    return out


def cross_queues(rng: np.random.Generator, x_c: float, motion: Motion | None = None) -> list[Agent]:
    """Vehicles waiting on the crossing road at both sides of the intersection at x_c."""
    out: list[Agent] = []
    line = ROAD_HALF + STOP_LINE_OFFSET
    for sign in (1.0, -1.0):  # +1: heading +y, waiting south of the main road
        for lane in (0.5, 1.5):
            if rng.random() < 0.4:
                lx = x_c + sign * lane * LANE_WIDTH
                out += queue(
                    rng, lx, -sign * line, sign * math.pi / 2, int(rng.integers(1, 3)), motion
                )
    return out


def walkers(rng: np.random.Generator, x_lo: float, x_hi: float, n_max: int = 2) -> list[Agent]:
    """Pedestrians walking along the sidewalks (never in the road)."""
    out: list[Agent] = []
    for _ in range(int(rng.integers(0, n_max + 1))):
        side = 1.0 if rng.random() < 0.5 else -1.0
        y = side * (ROAD_HALF + float(rng.uniform(0.6, SIDEWALK - 0.6)))
        yaw = 0.0 if rng.random() < 0.5 else math.pi
        m = Motion(float(rng.uniform(0.0, 1.5)))
        out.append(pedestrian(rng, float(rng.uniform(x_lo, x_hi)), y, yaw, m))
    return out
