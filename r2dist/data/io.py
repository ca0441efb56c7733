"""Read, validate and write dataset directories (``samples.jsonl`` + ``images/``).

Every stage trusts what ``load_dataset`` returns, so each row is checked here
once, and a bad row is reported by file, line and field rather than surfacing
later as a shape error deep inside training.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from PIL import Image

from r2dist.data.schema import NUM_WAYPOINTS, EgoState, Sample

SAMPLES_FILE = "samples.jsonl"
IMAGES_DIR = "images"
ORIGIN_TOL = 1e-6  # the current state must sit at the origin with heading 0

_TOP_KEYS = ("id", "image", "history", "future", "agents", "cot", "meta")
_STATE_KEYS = ("t", "x", "y", "heading", "speed", "accel", "steering")
_IMAGE_FORMATS = {"png": "PNG", "jpg": "JPEG", "jpeg": "JPEG"}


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


def iter_jsonl(path: str | Path) -> Iterator[tuple[int, dict[str, Any]]]:
    """Yield ``(line_no, object)`` for each non-blank line (1-based numbers).

    Raises DatasetError for a missing file, invalid JSON (a truncated line
    included) or a line that is not a JSON object.
    """
    path = Path(path)
    try:
        fh = path.open(encoding="utf-8")
    except OSError as e:
        raise DatasetError(f"cannot open: {e.strerror or e}", path=path) from None
    with fh:
        for line_no, text in enumerate(fh, start=1):
            if not text.strip():
                continue
            try:
                obj = json.loads(text)
            except json.JSONDecodeError as e:
                msg = f"invalid JSON ({e.msg} at column {e.colno})"
                raise DatasetError(msg, path=path, line=line_no) from None
            if not isinstance(obj, dict):
                msg = f"expected a JSON object, got {_type_name(obj)}"
                raise DatasetError(msg, path=path, line=line_no)
            yield line_no, obj


# ----------------------------------------------------------------------------- validation


def _type_name(v: Any) -> str:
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
        raise _FieldError(field, f"expected a number, got {_type_name(v)}")
    f = float(v)
    if not math.isfinite(f):
        raise _FieldError(field, f"expected a finite number, got {f}")
    return f


def _numbers(v: Any, n: int, field: str, what: str) -> list[float]:
    if not isinstance(v, list):
        raise _FieldError(field, f"expected a list of {n} numbers ({what}), got {_type_name(v)}")
    if len(v) != n:
        raise _FieldError(field, f"expected {n} numbers ({what}), got {len(v)}")
    return [_num(x, f"{field}[{i}]") for i, x in enumerate(v)]


def _str(v: Any, field: str) -> str:
    if not isinstance(v, str) or not v:
        raise _FieldError(field, f"expected a non-empty string, got {_type_name(v)}")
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
        raise _FieldError(field, f"expected an object, got {_type_name(v)}")
    _keys(v, _STATE_KEYS, field)
    speed = _num(v["speed"], f"{field}.speed")
    if speed < 0:
        raise _FieldError(f"{field}.speed", f"expected >= 0, got {speed}")
    ax, ay = _numbers(v["accel"], 2, f"{field}.accel", "ax, ay")
    steering = v["steering"]
    return EgoState(
        t=_num(v["t"], f"{field}.t"),
        x=_num(v["x"], f"{field}.x"),
        y=_num(v["y"], f"{field}.y"),
        heading=_num(v["heading"], f"{field}.heading"),
        speed=speed,
        accel=(ax, ay),
        steering=None if steering is None else _num(steering, f"{field}.steering"),
    )


def _history(v: Any) -> tuple[EgoState, ...]:
    if not isinstance(v, list) or not v:
        got = f"{len(v)} states" if isinstance(v, list) else _type_name(v)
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
            "future", f"expected a list of {NUM_WAYPOINTS} waypoints, got {_type_name(v)}"
        )
    if len(v) != NUM_WAYPOINTS:
        raise _FieldError("future", f"expected {NUM_WAYPOINTS} waypoints, got {len(v)}")
    pts = [_numbers(p, 2, f"future[{i}]", "x, y") for i, p in enumerate(v)]
    return np.asarray(pts, dtype=np.float64)


def _agents(v: Any) -> tuple[tuple[tuple[float, float, float, float, float], ...], ...]:
    if not isinstance(v, list) or len(v) != NUM_WAYPOINTS:
        got = f"{len(v)}" if isinstance(v, list) else _type_name(v)
        raise _FieldError(
            "agents", f"expected {NUM_WAYPOINTS} lists of boxes (one per future step), got {got}"
        )
    steps = []
    for k, step in enumerate(v):
        if not isinstance(step, list):
            raise _FieldError(f"agents[{k}]", f"expected a list of boxes, got {_type_name(step)}")
        boxes = []
        for j, box in enumerate(step):
            field = f"agents[{k}][{j}]"
            x, y, length, width, yaw = _numbers(box, 5, field, "x, y, length, width, yaw")
            if length <= 0 or width <= 0:
                raise _FieldError(field, f"expected length, width > 0, got {length}, {width}")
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
                raise _FieldError(field, f"keys must be strings, got {_type_name(k)}")
            _json_value(x, f"{field}.{k}")
    else:
        raise _FieldError(field, f"not a JSON value: {_type_name(v)}")


def _meta(v: Any) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise _FieldError("meta", f"expected an object, got {_type_name(v)}")
    for key in ("source", "scenario"):
        if key not in v:
            raise _FieldError(f"meta.{key}", "missing")
        _str(v[key], f"meta.{key}")
    _json_value(v, "meta")
    return dict(v)


def _image(v: Any) -> str:
    image = _str(v, "image")
    if Path(image).is_absolute():
        raise _FieldError(
            "image", f"expected a path relative to the dataset directory, got {image!r}"
        )
    return image


def _sample(obj: Mapping[str, Any]) -> Sample:
    _keys(obj, _TOP_KEYS, "")
    cot = obj["cot"]
    if cot is not None and not isinstance(cot, str):
        raise _FieldError("cot", f"expected a string or null, got {_type_name(cot)}")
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
        raise DatasetError(f"expected a JSON object, got {_type_name(obj)}", path=path, line=line)
    try:
        return _sample(obj)
    except _FieldError as e:
        raise DatasetError(e.message, path=path, line=line, field=e.field) from None


# ----------------------------------------------------------------------------- reading


@dataclass
class Dataset:
    """A loaded, validated dataset directory."""

    root: Path
    samples: list[Sample]

    def __len__(self) -> int:
        return len(self.samples)

    def __iter__(self) -> Iterator[Sample]:
        return iter(self.samples)

    def __getitem__(self, i: int) -> Sample:
        return self.samples[i]

    def by_id(self) -> dict[str, Sample]:
        return {s.id: s for s in self.samples}

    def image_path(self, sample: Sample) -> Path:
        return self.root / sample.image

    def load_image(self, sample: Sample) -> Image.Image:
        """The sample's image as RGB (decoded now, file closed)."""
        with Image.open(self.image_path(sample)) as im:
            return im.convert("RGB")


def load_dataset(path: str | Path, check_images: bool = True) -> Dataset:
    """Load and validate a dataset directory (or its ``samples.jsonl``).

    Raises DatasetError on the first bad row: invalid JSON, a missing, unknown
    or mistyped field, a non-finite number, a wrong count of waypoints or agent
    steps, a history not ending at the origin, a duplicate id, or (with
    ``check_images``) a missing image file.
    """
    path = Path(path)
    jsonl = path if path.is_file() else path / SAMPLES_FILE
    root = jsonl.parent
    if not jsonl.is_file():
        raise DatasetError(f"no {SAMPLES_FILE} (not a dataset directory)", path=path)
    samples: list[Sample] = []
    lines: dict[str, int] = {}
    for line_no, obj in iter_jsonl(jsonl):
        sample = sample_from_json(obj, path=jsonl, line=line_no)
        if sample.id in lines:
            msg = f"duplicate id {sample.id!r} (first on line {lines[sample.id]})"
            raise DatasetError(msg, path=jsonl, line=line_no, field="id")
        lines[sample.id] = line_no
        if check_images and not (root / sample.image).is_file():
            msg = f"image file not found: {root / sample.image}"
            raise DatasetError(msg, path=jsonl, line=line_no, field="image")
        samples.append(sample)
    if not samples:
        raise DatasetError("no samples", path=jsonl)
    return Dataset(root=root, samples=samples)


# ----------------------------------------------------------------------------- writing


def dumps_sample(sample: Sample) -> str:
    """One JSONL line (no newline): field order as in Sample, floats by repr."""
    return json.dumps(sample.to_json(), ensure_ascii=False, allow_nan=False, separators=(",", ":"))


def _image_bytes(image: Image.Image | bytes, ext: str) -> bytes:
    if isinstance(image, (bytes, bytearray)):
        return bytes(image)
    if not isinstance(image, Image.Image):
        raise TypeError(f"image must be a PIL image or bytes, got {type(image).__name__}")
    fmt = _IMAGE_FORMATS.get(ext.lower())
    if fmt is None:
        raise ValueError(
            f"cannot encode a PIL image as {ext!r}; use one of {sorted(_IMAGE_FORMATS)}"
        )
    buf = io.BytesIO()
    im = image.convert("RGB") if image.mode not in ("RGB", "L") else image
    # No pnginfo / exif: PIL then writes no timestamps, so the bytes are reproducible.
    if fmt == "PNG":
        im.save(buf, format="PNG", optimize=False, compress_level=6)
    else:
        im.save(buf, format="JPEG", quality=95)
    return buf.getvalue()


class DatasetWriter:
    """Write a dataset directory: ``images/<id>.<ext>`` and one JSONL line per sample.

    Use as a context manager. ``samples.jsonl`` is truncated on open unless
    ``append`` is set; each line is flushed as it is written, so a crash keeps
    every finished row. The same calls give byte-identical files.
    """

    def __init__(self, out_dir: str | Path, *, append: bool = False) -> None:
        self.root = Path(out_dir)
        self.path = self.root / SAMPLES_FILE
        self._append = append
        self._fh: io.TextIOWrapper | None = None
        self._ids: set[str] = set()
        self._line = 0
        self.count = 0

    def __enter__(self) -> DatasetWriter:
        (self.root / IMAGES_DIR).mkdir(parents=True, exist_ok=True)
        if self._append and self.path.exists():
            for line_no, obj in iter_jsonl(self.path):
                self._ids.add(str(obj.get("id")))
                self._line = line_no
        self._fh = self.path.open("a" if self._append else "w", encoding="utf-8", newline="\n")
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def add(
        self, sample: Sample | Mapping[str, Any], image: Image.Image | bytes, ext: str = "png"
    ) -> Sample:
        """Validate ``sample``, write its image and its line; returns the Sample written.

        The sample's ``image`` field is set to ``images/<id>.<ext>``.
        """
        if self._fh is None:
            raise RuntimeError("DatasetWriter.add outside its `with` block")
        line = self._line + 1
        obj = dict(sample.to_json() if isinstance(sample, Sample) else sample)
        sid = obj.get("id")
        if not isinstance(sid, str) or not sid or "/" in sid or "\\" in sid or sid.startswith("."):
            raise DatasetError(
                f"expected a file-name-safe id, got {sid!r}", path=self.path, line=line, field="id"
            )
        if sid in self._ids:
            raise DatasetError(f"duplicate id {sid!r}", path=self.path, line=line, field="id")
        ext = ext.lower().lstrip(".")
        obj["image"] = f"{IMAGES_DIR}/{sid}.{ext}"
        parsed = sample_from_json(obj, path=self.path, line=line)
        (self.root / parsed.image).write_bytes(_image_bytes(image, ext))
        self._fh.write(dumps_sample(parsed) + "\n")
        self._fh.flush()
        self._ids.add(sid)
        self._line = line
        self.count += 1
        return parsed
