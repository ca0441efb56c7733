"""Load the nuScenes metadata tables (``DATAROOT/VERSION/*.json``) without the devkit.

nuscenes-devkit pins numpy < 2 and r2dist runs on numpy 2, so the converter
reads the JSON tables itself. Each table is a JSON list of records with a
``token``; here every table becomes a dict keyed by token, plus the few derived
indices the converter needs (keyframe sample_data by channel, annotations by
sample, scenes by name) built once.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

TABLE_NAMES = (
    "attribute",
    "calibrated_sensor",
    "category",
    "ego_pose",
    "instance",
    "log",
    "map",
    "sample",
    "sample_annotation",
    "sample_data",
    "scene",
    "sensor",
    "visibility",
)

Record = dict[str, Any]


class NuScenesError(ValueError):
    """A nuScenes dataroot is missing something or is inconsistent; the message says what."""


@dataclass
class NuScenesTables:
    """The 13 tables indexed by token, and derived look-ups."""

    dataroot: Path
    version: str
    tables: dict[str, dict[str, Record]]
    keyframe_data: dict[tuple[str, str], Record] = field(default_factory=dict)
    annotations_by_sample: dict[str, list[Record]] = field(default_factory=dict)
    scenes_by_name: dict[str, Record] = field(default_factory=dict)

    def get(self, table: str, token: str) -> Record:
        """The record ``token`` of ``table``; NuScenesError when it does not exist."""
        try:
            return self.tables[table][token]
        except KeyError:
            raise NuScenesError(
                f"{self.version_dir / (table + '.json')}: no record with token {token!r}"
            ) from None

    @property
    def version_dir(self) -> Path:
        return self.dataroot / self.version

    def keyframe(self, sample_token: str, channel: str) -> Record:
        """The keyframe sample_data of ``channel`` for a sample."""
        try:
            return self.keyframe_data[(sample_token, channel)]
        except KeyError:
            raise NuScenesError(
                f"{self.version_dir / 'sample_data.json'}: sample {sample_token} has no "
                f"{channel} keyframe"
            ) from None

    def category_name(self, annotation: Record) -> str:
        instance = self.get("instance", annotation["instance_token"])
        return str(self.get("category", instance["category_token"])["name"])


def _read_table(path: Path) -> dict[str, Record]:
    if not path.is_file():
        raise NuScenesError(f"missing table {path.stem!r}: {path} not found")
    try:
        rows = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise NuScenesError(f"table {path.stem!r}: cannot read {path}: {e}") from None
    if not isinstance(rows, list):
        raise NuScenesError(f"table {path.stem!r}: {path} is not a JSON list of records")
    out: dict[str, Record] = {}
    for i, row in enumerate(rows):
        if not isinstance(row, dict) or not isinstance(row.get("token"), str):
            raise NuScenesError(f"table {path.stem!r}: {path} record {i} has no string 'token'")
        out[row["token"]] = row
    return out


def load_tables(dataroot: str | Path, version: str) -> NuScenesTables:
    """Read all 13 tables of ``dataroot/version``.

    Raises NuScenesError naming the missing version directory or the first
    missing or unreadable table (and its path).
    """
    dataroot = Path(dataroot)
    vdir = dataroot / version
    if not vdir.is_dir():
        raise NuScenesError(f"missing version directory: {vdir} not found")
    tables = {name: _read_table(vdir / f"{name}.json") for name in TABLE_NAMES}
    db = NuScenesTables(dataroot=dataroot, version=version, tables=tables)
    _index(db)
    return db


def _index(db: NuScenesTables) -> None:
    for sd in db.tables["sample_data"].values():
        if not sd.get("is_key_frame"):
            continue
        calib = db.get("calibrated_sensor", sd["calibrated_sensor_token"])
        channel = db.get("sensor", calib["sensor_token"])["channel"]
        db.keyframe_data[(sd["sample_token"], channel)] = sd
    by_sample: dict[str, list[Record]] = defaultdict(list)
    for ann in db.tables["sample_annotation"].values():
        by_sample[ann["sample_token"]].append(ann)
    db.annotations_by_sample = dict(by_sample)
    db.scenes_by_name = {str(s["name"]): s for s in db.tables["scene"].values()}


def scene_samples(db: NuScenesTables, scene: Record) -> list[Record]:
    """The scene's samples (keyframes) in time order, following the ``next`` links."""
    out: list[Record] = []
    token = scene["first_sample_token"]
    seen: set[str] = set()
    while token:
        if token in seen:
            raise NuScenesError(f"scene {scene['name']}: the sample 'next' links form a cycle")
        seen.add(token)
        sample = db.get("sample", token)
        out.append(sample)
        token = sample.get("next") or ""
    return out
