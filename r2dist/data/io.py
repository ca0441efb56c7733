"""Read, validate and write dataset directories (``samples.jsonl`` + ``images/``).

Every stage trusts what ``load_dataset`` returns, so each row is checked here
once, and a bad row is reported by file, line and field rather than surfacing
later as a shape error deep inside training. That includes its image: a path
inside the dataset directory (``r2dist.data.confine``) to a complete PNG or
JPEG within the pixel limit.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from PIL import Image

from r2dist.data.confine import PathEscape, image_problem, inside
from r2dist.data.schema import Sample
from r2dist.data.validate import DatasetError, sample_from_json, type_name

__all__ = [
    "IMAGES_DIR",
    "SAMPLES_FILE",
    "Dataset",
    "DatasetError",
    "DatasetWriter",
    "dumps_sample",
    "iter_jsonl",
    "load_dataset",
    "sample_from_json",
]

SAMPLES_FILE = "samples.jsonl"
IMAGES_DIR = "images"
_IMAGE_FORMATS = {"png": "PNG", "jpg": "JPEG", "jpeg": "JPEG"}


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
                msg = f"expected a JSON object, got {type_name(obj)}"
                raise DatasetError(msg, path=path, line=line_no)
            yield line_no, obj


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
        """The sample's image file; DatasetError if its path leaves the dataset directory."""
        try:
            return inside(self.root, sample.image)
        except PathEscape as e:
            raise DatasetError(str(e), path=self.root / SAMPLES_FILE, field="image") from None

    def load_image(self, sample: Sample) -> Image.Image:
        """The sample's image as RGB (decoded now, file closed)."""
        with Image.open(self.image_path(sample)) as im:
            return im.convert("RGB")


def load_dataset(path: str | Path, check_images: bool = True) -> Dataset:
    """Load and validate a dataset directory (or its ``samples.jsonl``).

    Raises DatasetError on the first bad row: invalid JSON, a missing, unknown
    or mistyped field, a non-finite number or one beyond a physical bound, a
    wrong count of waypoints or agent steps, a history not ending at the origin,
    a duplicate id, an image path leaving the directory, or (with
    ``check_images``) an image file that is missing or not a usable image.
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
        if check_images:
            problem = _image_file_problem(root, sample.image)
            if problem:
                raise DatasetError(problem, path=jsonl, line=line_no, field="image")
        samples.append(sample)
    if not samples:
        raise DatasetError("no samples", path=jsonl)
    return Dataset(root=root, samples=samples)


def _image_file_problem(root: Path, name: str) -> str | None:
    try:
        path = inside(root, name)
    except PathEscape as e:
        return str(e)
    if not path.is_file():
        return f"image file not found: {path}"
    problem = image_problem(path)
    return f"{path}: {problem}" if problem else None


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
        if not ext.isalnum():
            raise ValueError(f"image extension must be letters and digits, got {ext!r}")
        obj["image"] = f"{IMAGES_DIR}/{sid}.{ext}"
        parsed = sample_from_json(obj, path=self.path, line=line)
        (self.root / parsed.image).write_bytes(_image_bytes(image, ext))
        self._fh.write(dumps_sample(parsed) + "\n")
        self._fh.flush()
        self._ids.add(sid)
        self._line = line
        self.count += 1
        return parsed
