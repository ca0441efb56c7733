"""Validation of one dataset row: every field, type and invariant of the schema.

``sample_from_json`` turns a JSON object into a Sample or raises DatasetError
naming the field at fault; ``r2dist.data.io`` adds the file and line.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from r2dist.data.confine import relative_problem
from r2dist.data.schema import EgoState, Sample
from r2dist.driving.kinematics import NUM_WAYPOINTS

ORIGIN_TOL = 1e-6  # the current state must sit at the origin with heading 0
# Physical bounds: beyond them a value is a unit or frame error (a global map
# coordinate, millimetres), never a 3 s driving scene in the ego frame.
MAX_DISTANCE_M = 1000.0  # |x|, |y| of every state, waypoint and agent box
MAX_SPEED_MS = 100.0
MAX_ACCEL_MS2 = 50.0
MAX_BOX_M = 50.0  # agent length and width

_TOP_KEYS = ("id", "image", "history", "future", "agents", "cot", "meta")
_STATE_KEYS = ("t", "x", "y", "heading", "speed", "accel", "steering")


class DatasetError(ValueError):
    """A dataset file is malformed; the message names file, line and field."""

    def __init__(
        self,
        message: str,
        *,
        path: str | Path | None = None,
        line: int | None = None,
        field: str | None = None,
    ) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.field = field
        self.reason = message
        where = self.path or "<sample>"
        if line is not None:
            where += f":{line}"
        text = f"field '{field}': {message}" if field is not None else message
        super().__init__(f"{where}: {text}")


class _FieldError(Exception):
    """Raised by the validators; ``load_dataset`` adds the file and line."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field
        self.message = message


def type_name(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, (int, float)):
        return "number"
    if isinstance(v, str):
        return "string"
    if isinstance(v, list):
        return "list"
    if isinstance(v, dict):
        return "object"
    return type(v).__name__


def _num(v: Any, field: str) -> float:
    """A finite JSON number (bools are not numbers)."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        raise _FieldError(field, f"expected a number, got {type_name(v)}")
    f = float(v)
    if not math.isfinite(f):
        raise _FieldError(field, f"expected a finite number, got {f}")
    return f


def _bounded(value: float, limit: float, field: str, unit: str) -> float:
    if abs(value) > limit:
        raise _FieldError(field, f"expected |value| <= {limit:g} {unit} (a physical bound), got {value}")
    return value


def _numbers(v: Any, n: int, field: str, what: str) -> list[float]:
    if not isinstance(v, list):
        raise _FieldError(field, f"expected a list of {n} numbers ({what}), got {type_name(v)}")
    if len(v) != n:
        raise _FieldError(field, f"expected {n} numbers ({what}), got {len(v)}")
    return [_num(x, f"{field}[{i}]") for i, x in enumerate(v)]


def _str(v: Any, field: str) -> str:
    if not isinstance(v, str) or not v:
        raise _FieldError(field, f"expected a non-empty string, got {type_name(v)}")
    return v


def _keys(obj: Mapping[str, Any], required: tuple[str, ...], field: str) -> None:
    missing = [k for k in required if k not in obj]
    if missing:
        name = f"{field}.{missing[0]}" if field else missing[0]
        raise _FieldError(name, "missing")
    extra = sorted(set(obj) - set(required))
    if extra:
        name = f"{field}.{extra[0]}" if field else extra[0]
        raise _FieldError(name, "unknown field")


def _state(v: Any, field: str) -> EgoState:
    if not isinstance(v, dict):
        raise _FieldError(field, f"expected an object, got {type_name(v)}")
    _keys(v, _STATE_KEYS, field)
    speed = _bounded(_num(v["speed"], f"{field}.speed"), MAX_SPEED_MS, f"{field}.speed", "m/s")
    if speed < 0:
        raise _FieldError(f"{field}.speed", f"expected >= 0, got {speed}")
    ax, ay = _numbers(v["accel"], 2, f"{field}.accel", "ax, ay")
    for i, a in enumerate((ax, ay)):
        _bounded(a, MAX_ACCEL_MS2, f"{field}.accel[{i}]", "m/s^2")
    steering = v["steering"]
    return EgoState(
        t=_num(v["t"], f"{field}.t"),
        x=_bounded(_num(v["x"], f"{field}.x"), MAX_DISTANCE_M, f"{field}.x", "m"),
        y=_bounded(_num(v["y"], f"{field}.y"), MAX_DISTANCE_M, f"{field}.y", "m"),
        heading=_num(v["heading"], f"{field}.heading"),
        speed=speed,
        accel=(ax, ay),
        steering=None if steering is None else _num(steering, f"{field}.steering"),
    )


def _history(v: Any) -> tuple[EgoState, ...]:
    if not isinstance(v, list) or not v:
        got = f"{len(v)} states" if isinstance(v, list) else type_name(v)
        raise _FieldError("history", f"expected a non-empty list of states, got {got}")
    states = tuple(_state(s, f"history[{i}]") for i, s in enumerate(v))
    for i, s in enumerate(states):
        if s.t > ORIGIN_TOL:
            raise _FieldError(f"history[{i}].t", f"expected t <= 0, got {s.t}")
        if i and s.t <= states[i - 1].t:
            raise _FieldError(
                f"history[{i}].t", f"times must increase, got {s.t} after {states[i - 1].t}"
            )
    last, k = states[-1], len(states) - 1
    for name in ("t", "x", "y", "heading"):
        value = getattr(last, name)
        if abs(value) > ORIGIN_TOL:
            msg = f"the current (last) state must have {name} = 0, got {value}"
            raise _FieldError(f"history[{k}].{name}", msg)
    return states


def _future(v: Any) -> np.ndarray:
    if not isinstance(v, list):
        raise _FieldError(
            "future", f"expected a list of {NUM_WAYPOINTS} waypoints, got {type_name(v)}"
        )
    if len(v) != NUM_WAYPOINTS:
        raise _FieldError("future", f"expected {NUM_WAYPOINTS} waypoints, got {len(v)}")
    pts = [_numbers(p, 2, f"future[{i}]", "x, y") for i, p in enumerate(v)]
    for i, point in enumerate(pts):
        for j, c in enumerate(point):
            _bounded(c, MAX_DISTANCE_M, f"future[{i}][{j}]", "m")
    return np.asarray(pts, dtype=np.float64)


def _agents(v: Any) -> tuple[tuple[tuple[float, float, float, float, float], ...], ...]:
    if not isinstance(v, list) or len(v) != NUM_WAYPOINTS:
        got = f"{len(v)}" if isinstance(v, list) else type_name(v)
        raise _FieldError(
            "agents", f"expected {NUM_WAYPOINTS} lists of boxes (one per future step), got {got}"
        )
    steps = []
    for k, step in enumerate(v):
        if not isinstance(step, list):
            raise _FieldError(f"agents[{k}]", f"expected a list of boxes, got {type_name(step)}")
        boxes = []
        for j, box in enumerate(step):
            field = f"agents[{k}][{j}]"
            x, y, length, width, yaw = _numbers(box, 5, field, "x, y, length, width, yaw")
            if length <= 0 or width <= 0:
                raise _FieldError(field, f"expected length, width > 0, got {length}, {width}")
            for name, value, limit in (("x", x, MAX_DISTANCE_M), ("y", y, MAX_DISTANCE_M),
                                       ("length", length, MAX_BOX_M), ("width", width, MAX_BOX_M)):
                _bounded(value, limit, f"{field}.{name}", "m")
            boxes.append((x, y, length, width, yaw))
        steps.append(tuple(boxes))
    return tuple(steps)


def _json_value(v: Any, field: str) -> None:
    """``meta`` may hold any JSON, but only finite numbers."""
    if v is None or isinstance(v, (str, bool)):
        return
    if isinstance(v, (int, float)):
        _num(v, field)
    elif isinstance(v, list):
        for i, x in enumerate(v):
            _json_value(x, f"{field}[{i}]")
    elif isinstance(v, dict):
        for k, x in v.items():
            if not isinstance(k, str):
                raise _FieldError(field, f"keys must be strings, got {type_name(k)}")
            _json_value(x, f"{field}.{k}")
    else:
        raise _FieldError(field, f"not a JSON value: {type_name(v)}")


def _meta(v: Any) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise _FieldError("meta", f"expected an object, got {type_name(v)}")
    for key in ("source", "scenario"):
        if key not in v:
            raise _FieldError(f"meta.{key}", "missing")
        _str(v[key], f"meta.{key}")
    _json_value(v, "meta")
    return dict(v)


def _image(v: Any) -> str:
    image = _str(v, "image")
    problem = relative_problem(image)
    if problem:
        raise _FieldError("image", f"{image!r} is {problem}")
    return image


def _sample(obj: Mapping[str, Any]) -> Sample:
    _keys(obj, _TOP_KEYS, "")
    cot = obj["cot"]
    if cot is not None and not isinstance(cot, str):
        raise _FieldError("cot", f"expected a string or null, got {type_name(cot)}")
    return Sample(
        id=_str(obj["id"], "id"),
        image=_image(obj["image"]),
        history=_history(obj["history"]),
        future=_future(obj["future"]),
        agents=_agents(obj["agents"]),
        cot=cot,
        meta=_meta(obj["meta"]),
    )


def sample_from_json(
    obj: Mapping[str, Any], *, path: str | Path | None = None, line: int | None = None
) -> Sample:
    """Validate one row and build its Sample (numbers become Python floats).

    Raises DatasetError naming ``path``/``line`` (when given) and the field.
    Image existence is not checked here (it needs the dataset root).
    """
    if not isinstance(obj, Mapping):
        raise DatasetError(f"expected a JSON object, got {type_name(obj)}", path=path, line=line)
    try:
        return _sample(obj)
    except _FieldError as e:
        raise DatasetError(e.message, path=path, line=line, field=e.field) from None
