"""Tiny driving samples and datasets for the CoT tests (written in the README schema)."""

from __future__ import annotations

import json
from pathlib import Path

from PIL import Image

from r2dist.data.cot.template import template_cot
from r2dist.data.io import sample_from_json
from r2dist.data.prompts import format_response
from r2dist.data.schema import Sample

# ----------------------------------------------------------------------------- samples


def row(i: int, speed: float = 8.0, ax: float = 0.4, cues: dict | None = None) -> dict:
    """One samples.jsonl row: constant acceleration history, a gently left future."""
    history = []
    for k in range(5, -1, -1):
        t = -0.5 * k
        history.append(
            {
                "t": t,
                "x": speed * t + 0.5 * ax * t * t if k else 0.0,
                "y": 0.0,
                "heading": 0.0,
                "speed": max(0.0, speed + ax * t),
                "accel": [ax + 0.1 * (k % 2), 0.05 * k],
                "steering": None if k == 5 else 0.01 * k,
            }
        )
    future = [[speed * 0.5 * j + 0.1 * i, 0.02 * j * j] for j in range(1, 7)]
    agents = [[[20.0 + 2 * j, 3.5, 4.5, 1.9, 0.0]] for j in range(6)]
    meta = {"source": "test", "scenario": "cruise", "cues": cues or {"command": "straight"}}
    return {
        "id": f"s{i}",
        "image": f"images/s{i}.png",
        "history": history,
        "future": future,
        "agents": agents,
        "cot": None,
        "meta": meta,
    }


def write_dataset(root: Path, n: int = 4) -> Path:
    (root / "images").mkdir(parents=True)
    with (root / "samples.jsonl").open("w") as fh:
        for i in range(n):
            fh.write(json.dumps(row(i, speed=4.0 + i)) + "\n")
            Image.new("RGB", (8, 6), (10 * i, 0, 0)).save(root / "images" / f"s{i}.png")
    return root


def sample(**kw) -> Sample:
    return sample_from_json(row(0, **kw))


RED = {
    "command": "left",
    "light": "red",
    "light_distance": 30.0,
    "lead_gap": 15.0,
    "lead_speed": 2.0,
}


def full_response(s: Sample, style: str = "full", d: int = 2) -> str:
    return format_response(template_cot(s, style, d), s.future, d)
