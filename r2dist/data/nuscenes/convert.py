"""nuScenes keyframes -> r2dist samples (docs/method.md §1, §6).

One sample per keyframe that has at least ``min_history`` keyframes up to and
including it (finite differences need three) and six after it in its scene
(the 3 s future); the others are skipped and counted. Everything is expressed
in the current keyframe's ego frame, taken from the ego pose of the
``pose_channel`` keyframe (LIDAR_TOP by default: the sample timestamp and the
annotations belong to the lidar sweep). Derivatives use past keyframes only,
so no input feature sees the future.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from r2dist.data.confine import PathEscape, inside
from r2dist.data.io import DatasetWriter
from r2dist.data.nuscenes import cues
from r2dist.data.nuscenes.can_bus import CanBusSteering
from r2dist.data.nuscenes.frames import EgoFrame
from r2dist.data.nuscenes.splits import split_scene_names
from r2dist.data.nuscenes.tables import (
    NuScenesError,
    NuScenesTables,
    Record,
    load_tables,
    scene_samples,
)
from r2dist.data.schema import EgoState, Sample
from r2dist.driving.kinematics import NUM_WAYPOINTS
from r2dist.driving.vehicle import EGO_BOX_KEY, NUSCENES_EGO

IMAGE_CHANNEL = "CAM_FRONT"
POSE_CHANNELS = ("LIDAR_TOP", "CAM_FRONT")
HISTORY_POINTS = 6  # the current keyframe + 5 past: 2.5 s at 2 Hz, as the paper's prompts
MIN_HISTORY = 3  # keyframes (current included) needed for velocity and acceleration
AGENT_PREFIXES = ("vehicle.", "human.")  # cyclists are vehicle.bicycle / vehicle.motorcycle


@dataclass(frozen=True)
class Keyframe:
    """One sample of a scene with the pose used for it."""

    sample_token: str
    utime: int  # microseconds: the pose channel's keyframe timestamp
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]  # [w, x, y, z]
    image: Path
    annotations: tuple[Record, ...]


@dataclass
class ConvertStats:
    """What a conversion wrote and skipped."""

    scenes: int = 0
    keyframes: int = 0
    written: int = 0
    skipped_no_future: int = 0  # fewer than 6 keyframes after it in its scene
    skipped_short_history: int = 0  # fewer than min_history keyframes up to it


def scene_keyframes(db: NuScenesTables, scene: Record, pose_channel: str) -> list[Keyframe]:
    """The scene's keyframes in time order with their poses, images and annotations."""
    frames = []
    for sample in scene_samples(db, scene):
        sd = db.keyframe(sample["token"], pose_channel)
        pose = db.get("ego_pose", sd["ego_pose_token"])
        cam = db.keyframe(sample["token"], IMAGE_CHANNEL)
        frames.append(
            Keyframe(
                sample_token=sample["token"],
                utime=int(sd["timestamp"]),
                translation=tuple(map(float, pose["translation"])),
                rotation=tuple(map(float, pose["rotation"])),
                image=_image_path(db, cam),
                annotations=tuple(db.annotations_by_sample.get(sample["token"], ())),
            )
        )
    return frames


def _image_path(db: NuScenesTables, cam: Record) -> Path:
    """The camera file a table row names, refused when it leads out of the dataroot."""
    try:
        return inside(db.dataroot, str(cam["filename"]))
    except PathEscape as e:
        raise NuScenesError(f"sample_data {cam.get('token', '?')}: filename {e}") from None


def _lagrange_d1_d2(t: Sequence[float], p: np.ndarray, at: float) -> tuple[np.ndarray, np.ndarray]:
    """First and second derivative at ``at`` of the quadratic through 3 points (t, p)."""
    t0, t1, t2 = t
    c0 = 1.0 / ((t0 - t1) * (t0 - t2))
    c1 = 1.0 / ((t1 - t0) * (t1 - t2))
    c2 = 1.0 / ((t2 - t0) * (t2 - t1))
    d1 = c0 * (2 * at - t1 - t2) * p[0] + c1 * (2 * at - t0 - t2) * p[1]
    d1 = d1 + c2 * (2 * at - t0 - t1) * p[2]
    d2 = 2.0 * (c0 * p[0] + c1 * p[1] + c2 * p[2])
    return d1, d2


def _derivatives(t: np.ndarray, p: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
    """Derivatives at index j from 3 consecutive points centred on j, clipped to the data."""
    s = min(max(j - 1, 0), len(t) - 3)
    return _lagrange_d1_d2(t[s : s + 3], p[s : s + 3], float(t[j]))


def _history(
    frames: list[Keyframe], i: int, frame: EgoFrame, steering: Callable[[int], float | None]
) -> tuple[tuple[EgoState, ...], float]:
    """History states (oldest first) and the current yaw rate, from keyframes 0..i only."""
    lo = max(0, i - HISTORY_POINTS)  # one extra so the oldest state gets a centred difference
    past = frames[lo : i + 1]
    t = np.array([(f.utime - frames[i].utime) * 1e-6 for f in past])
    xy = np.array([frame.xy(f.translation) for f in past])
    heading = np.unwrap([frame.yaw(f.rotation) for f in past])
    states = []
    first = max(0, len(past) - HISTORY_POINTS)
    for j in range(first, len(past)):
        vel, acc = _derivatives(t, xy, j)
        current = j == len(past) - 1
        states.append(
            EgoState(
                t=0.0 if current else float(t[j]),
                x=0.0 if current else float(xy[j, 0]),
                y=0.0 if current else float(xy[j, 1]),
                heading=0.0 if current else float(heading[j]),
                speed=float(np.hypot(vel[0], vel[1])),
                accel=(float(acc[0]), float(acc[1])),
                steering=steering(past[j].utime),
            )
        )
    yaw_rate, _ = _derivatives(t, heading[:, None], len(past) - 1)
    return tuple(states), float(yaw_rate[0])


def _box(frame: EgoFrame, ann: Record) -> tuple[float, float, float, float, float]:
    """[x, y, length, width, yaw]; nuScenes ``size`` is [width, length, height]."""
    x, y = frame.xy(ann["translation"])
    width, length = float(ann["size"][0]), float(ann["size"][1])
    return (x, y, length, width, frame.yaw(ann["rotation"]))


def _agent_speed(db: NuScenesTables, ann: Record) -> float | None:
    """Ground speed from this annotation and its previous one (past only)."""
    if not ann.get("prev"):
        return None
    prev = db.get("sample_annotation", ann["prev"])
    dt = (
        db.get("sample", ann["sample_token"])["timestamp"]
        - db.get("sample", prev["sample_token"])["timestamp"]
    ) * 1e-6
    if dt <= 0:
        return None
    dx = np.subtract(ann["translation"][:2], prev["translation"][:2])
    return float(np.hypot(dx[0], dx[1]) / dt)


def _is_agent(db: NuScenesTables, ann: Record) -> bool:
    return db.category_name(ann).startswith(AGENT_PREFIXES)


def build_sample(
    db: NuScenesTables, frames: list[Keyframe], i: int, scene: str, can: CanBusSteering | None
) -> Sample:
    """The sample of keyframe ``i`` (needs ``i >= 2`` and six keyframes after it)."""
    cur = frames[i]
    frame = EgoFrame(cur.translation, cur.rotation)

    def steer(utime: int) -> float | None:
        return None if can is None else can.steering(scene, utime)

    history, yaw_rate = _history(frames, i, frame, steer)
    ahead = frames[i + 1 : i + 1 + NUM_WAYPOINTS]
    future = np.array([frame.xy(f.translation) for f in ahead])
    agents = tuple(tuple(_box(frame, a) for a in f.annotations if _is_agent(db, a)) for f in ahead)
    now = [
        cues.Agent(db.category_name(a), *frame.xy(a["translation"]), _agent_speed(db, a))
        for a in cur.annotations
        if _is_agent(db, a)
    ]
    speed = history[-1].speed
    scene_cues = cues.scene_cues(now, cues.path_curvature(speed, yaw_rate))
    last_dt = (ahead[-1].utime - ahead[-2].utime) * 1e-6
    label = cues.scenario(future, last_dt, frame.yaw(ahead[-1].rotation), speed)
    return Sample(
        id=f"nusc_{cur.sample_token}",
        image="",  # set by DatasetWriter.add
        history=history,
        future=future,
        agents=agents,
        cot=None,
        meta={
            "source": "nuscenes",
            "scenario": label,
            "scene": scene,
            "sample_token": cur.sample_token,
            "cues": {"command": cues.command(future), **scene_cues},
            EGO_BOX_KEY: list(NUSCENES_EGO),
        },
    )


def iter_samples(
    db: NuScenesTables,
    scene_names: Sequence[str],
    stats: ConvertStats,
    *,
    pose_channel: str = "LIDAR_TOP",
    min_history: int = MIN_HISTORY,
    on_keyframe: Callable[[], None] | None = None,
) -> Iterator[tuple[Sample, Path]]:
    """Yield (sample, CAM_FRONT image path) per usable keyframe; counts go to ``stats``."""
    if pose_channel not in POSE_CHANNELS:
        raise NuScenesError(f"pose channel {pose_channel!r} not one of {', '.join(POSE_CHANNELS)}")
    if not MIN_HISTORY <= min_history <= HISTORY_POINTS:
        raise NuScenesError(f"min_history must be in {MIN_HISTORY}..{HISTORY_POINTS}")
    can = CanBusSteering(db.dataroot)
    for name in scene_names:
        frames = scene_keyframes(db, db.scenes_by_name[name], pose_channel)
        stats.scenes += 1
        for i in range(len(frames)):
            stats.keyframes += 1
            if i + NUM_WAYPOINTS >= len(frames):
                stats.skipped_no_future += 1
            elif i + 1 < min_history:
                stats.skipped_short_history += 1
            else:
                yield build_sample(db, frames, i, name, can), frames[i].image
            if on_keyframe is not None:
                on_keyframe()


def write_samples(
    samples: Iterator[tuple[Sample, Path]], out_dir: str | Path, limit: int | None = None
) -> int:
    """Write samples and copy their images byte for byte; returns how many were written."""
    n = 0
    with DatasetWriter(out_dir) as writer:
        for sample, image in samples:
            try:
                data = image.read_bytes()
            except OSError as e:
                raise NuScenesError(f"cannot read CAM_FRONT image {image}: {e.strerror}") from None
            writer.add(sample, data, ext=image.suffix.lstrip(".").lower() or "jpg")
            n += 1
            if limit is not None and n >= limit:
                break
    return n


def convert(
    dataroot: str | Path,
    version: str,
    split: str,
    out_dir: str | Path,
    *,
    limit: int | None = None,
    pose_channel: str = "LIDAR_TOP",
    min_history: int = MIN_HISTORY,
) -> ConvertStats:
    """Convert one official split of a nuScenes dataroot into a dataset directory."""
    db = load_tables(dataroot, version)
    names = split_scene_names(version, split, db.scenes_by_name)
    stats = ConvertStats()
    it = iter_samples(db, names, stats, pose_channel=pose_channel, min_history=min_history)
    stats.written = write_samples(it, out_dir, limit)
    return stats


def scene_keyframe_count(db: NuScenesTables, scene_names: Sequence[str]) -> int:
    """Total keyframes of the scenes (for a progress bar), from ``nbr_samples``."""
    return sum(int(db.scenes_by_name[n].get("nbr_samples", 0)) for n in scene_names)
