"""Fabricate a small nuScenes dataroot (all 13 tables) with analytic ground truth.

Not a test file: ``tests/test_nuscenes.py`` imports it. Each scene's ego
drives a circular arc (or a straight line) in the global frame with constant
tangential acceleration, from a non-trivial position and yaw, so every
expected value in the ego frame has a closed form. Keyframe timestamps are
jittered (real keyframes are not exactly 0.5 s apart) and CAM_FRONT fires a few
ms after LIDAR_TOP, so the pose channel matters. Non-keyframe sweeps are
present and must be ignored.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from PIL import Image

N_KEYFRAMES = 13
CAM_DELAY_US = 8_000
LOGFILE = "n015-2018-07-18-11-07-57+0800"
# name -> (x, y, z) of the calibrated sensor, rotation; only realism, never read
_SENSORS = {
    "CAM_FRONT": ("camera", [1.70, 0.016, 1.51], [0.4998, -0.5030, 0.4997, -0.4974]),
    "LIDAR_TOP": ("lidar", [0.985, 0.0, 1.84], [0.7065, -0.0153, 0.0175, -0.7073]),
    "CAM_BACK": ("camera", [0.028, 0.0, 1.58], [0.5037, -0.4977, -0.4995, 0.4990]),
}
_CATEGORIES = (
    "vehicle.car",
    "vehicle.truck",
    "vehicle.bicycle",
    "human.pedestrian.adult",
    "movable_object.trafficcone",
)


# written independently of r2dist's TABLE_NAMES on purpose
_TABLES = (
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


def token(*parts: object) -> str:
    return hashlib.md5("/".join(map(str, parts)).encode()).hexdigest()


def yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


@dataclass(frozen=True)
class EgoMotion:
    """An arc of signed radius (inf = straight), constant tangential accel, stops at v = 0."""

    start: tuple[float, float]
    yaw0: float
    radius: float  # > 0 curves left
    v0: float
    accel: float

    def s(self, t: float) -> float:
        if self.accel < 0:
            t = min(t, -self.v0 / self.accel)
        return self.v0 * t + 0.5 * self.accel * t * t

    def speed(self, t: float) -> float:
        return max(0.0, self.v0 + self.accel * t)

    def yaw(self, t: float, ahead: float = 0.0) -> float:
        return self.yaw0 + (self.s(t) + ahead) / self.radius

    def xy(self, t: float, ahead: float = 0.0) -> tuple[float, float]:
        x0, y0 = self.start
        d = self.s(t) + ahead
        if math.isinf(self.radius):
            return x0 + d * math.cos(self.yaw0), y0 + d * math.sin(self.yaw0)
        r = self.radius
        cx, cy = x0 - r * math.sin(self.yaw0), y0 + r * math.cos(self.yaw0)
        psi = self.yaw(t, ahead)
        return cx + r * math.sin(psi), cy - r * math.cos(psi)

    def z(self, t: float) -> float:
        return 1.2 + 0.01 * self.s(t)

    def to_ego(self, t_ref: float, xy: tuple[float, float]) -> tuple[float, float]:
        """A global point in the ego frame at ``t_ref`` (2-D rotation by -yaw)."""
        ox, oy = self.xy(t_ref)
        c, s = math.cos(self.yaw(t_ref)), math.sin(self.yaw(t_ref))
        dx, dy = xy[0] - ox, xy[1] - oy
        return c * dx + s * dy, -s * dx + c * dy


@dataclass(frozen=True)
class Track:
    """An annotated object: pose(t) -> (x, y, yaw) global, on keyframes ``frames``."""

    name: str
    category: str
    size: tuple[float, float, float]  # nuScenes order: width, length, height
    pose: Callable[[float], tuple[float, float, float]]
    frames: range
    attribute: str | None = None


LEAD_GAP = 14.0  # m of arc ahead of the ego
PED_AT = (5, 9.0, -1.0)  # the pedestrian stands at (x, y) in the ego frame of keyframe 5


@dataclass(frozen=True)
class Scene:
    name: str
    ego: EgoMotion
    can: str | None  # "feedback", "monitor" or None
    t0_us: int

    def lidar_us(self, k: int) -> int:
        return self.t0_us + 500_000 * k + round(12_000 * math.sin(1.7 * k + 0.3))

    def cam_us(self, k: int) -> int:
        return self.lidar_us(k) + CAM_DELAY_US

    def t(self, utime: int) -> float:
        return (utime - self.t0_us) * 1e-6

    def steering(self, t: float) -> float:
        """Steering (rad, positive left) the CAN files encode."""
        return 0.3 + 0.05 * t if self.can == "feedback" else math.radians(-20.0 - 2.0 * t)

    def tracks(self) -> list[Track]:
        ego = self.ego
        tp = self.t(self.lidar_us(PED_AT[0]))
        c, s = math.cos(ego.yaw(tp)), math.sin(ego.yaw(tp))
        px, py = ego.xy(tp)
        ped = (px + c * PED_AT[1] - s * PED_AT[2], py + s * PED_AT[1] + c * PED_AT[2], 0.4)
        truck_start = ego.xy(0.0)
        ty0 = ego.yaw0 + 0.7
        # starts 30 m ahead, 14 m left of the ego's start, driving away at 5 m/s
        ox = truck_start[0] + 30 * math.cos(ego.yaw0) - 14 * math.sin(ego.yaw0)
        oy = truck_start[1] + 30 * math.sin(ego.yaw0) + 14 * math.cos(ego.yaw0)
        return [
            Track(
                "lead",
                "vehicle.car",
                (1.8, 4.6, 1.5),
                lambda t: (*ego.xy(t, LEAD_GAP), ego.yaw(t, LEAD_GAP)),
                range(N_KEYFRAMES),
                "vehicle.moving",
            ),
            Track(
                "truck",
                "vehicle.truck",
                (2.5, 7.0, 3.0),
                lambda t: (ox + 5 * t * math.cos(ty0), oy + 5 * t * math.sin(ty0), ty0),
                range(2, 11),
                "vehicle.moving",
            ),
            Track("ped", "human.pedestrian.adult", (0.7, 0.6, 1.8), lambda t: ped, range(3, 9)),
            Track(
                "cone",
                "movable_object.trafficcone",
                (0.4, 0.4, 0.8),
                lambda t: (*ego.xy(0.0, 20.0), 0.0),
                range(N_KEYFRAMES),
            ),
        ]


def default_scenes(names: tuple[str, str, str, str] | None = None) -> list[Scene]:
    """Left-curving accelerating, right-curving accelerating, stopping, straight accelerating."""
    names = names or ("scene-0061", "scene-0553", "scene-0103", "scene-0916")
    base = 1_531_883_530_000_000
    motions = (
        EgoMotion((411.3, 1180.7), 2.0, 40.0, 4.0, 0.8),
        EgoMotion((1520.0, 830.5), -2.6, -45.0, 6.0, 0.6),
        EgoMotion((820.2, 1612.9), 0.9, 80.0, 5.0, -1.0),
        EgoMotion((233.0, 402.0), -1.1, math.inf, 3.0, 1.2),
    )
    cans = ("feedback", "monitor", None, None)
    return [
        Scene(n, m, c, base + 100_000_000 * i)
        for i, (n, m, c) in enumerate(zip(names, motions, cans, strict=True))
    ]


def make_dataroot(
    root: Path, version: str = "v1.0-mini", scenes: list[Scene] | None = None, can_bus: bool = True
) -> list[Scene]:
    """Write ``root/version/*.json``, ``root/samples/CAM_FRONT/*.jpg`` and ``root/can_bus``."""
    scenes = scenes if scenes is not None else default_scenes()
    t: dict[str, list[dict]] = {k: [] for k in _TABLES}
    t["sensor"] = [
        {"token": token("sensor", c), "channel": c, "modality": m}
        for c, (m, _, _) in _SENSORS.items()
    ]
    t["category"] = [{"token": token("cat", c), "name": c, "description": c} for c in _CATEGORIES]
    t["attribute"] = [
        {"token": token("attr", a), "name": a, "description": a}
        for a in ("vehicle.moving", "vehicle.parked", "pedestrian.standing", "cycle.with_rider")
    ]
    t["visibility"] = [
        {"token": str(i + 1), "level": lv, "description": f"visibility of whole object is {lv}"}
        for i, lv in enumerate(("v0-40", "v40-60", "v60-80", "v80-100"))
    ]
    for scene in scenes:
        _write_scene(root, scene, t, can_bus)
    t["map"] = [
        {
            "token": token("map"),
            "log_tokens": [row["token"] for row in t["log"]],
            "category": "semantic_prior",
            "filename": "maps/53992ee3023e5494b90c316c183be829.png",
        }
    ]
    vdir = root / version
    vdir.mkdir(parents=True, exist_ok=True)
    for name, rows in t.items():
        (vdir / f"{name}.json").write_text(json.dumps(rows, indent=0))
    return scenes


def _link(rows: list[dict]) -> None:
    for a, b in zip(rows, rows[1:], strict=False):
        a["next"], b["prev"] = b["token"], a["token"]


def _write_scene(root: Path, sc: Scene, t: dict[str, list[dict]], can_bus: bool) -> None:
    log = token("log", sc.name)
    t["log"].append(
        dict(
            token=log,
            logfile=LOGFILE,
            vehicle="n015",
            date_captured="2018-07-18",
            location="singapore-onenorth",
        )
    )
    calib = {}
    for ch, (_, xyz, rot) in _SENSORS.items():
        calib[ch] = token("calib", sc.name, ch)
        intr = [[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]]
        t["calibrated_sensor"].append(
            dict(
                token=calib[ch],
                sensor_token=token("sensor", ch),
                translation=xyz,
                rotation=rot,
                camera_intrinsic=intr if ch.startswith("CAM") else [],
            )
        )
    samples = [
        dict(
            token=token("sample", sc.name, k),
            timestamp=sc.lidar_us(k),
            prev="",
            next="",
            scene_token=token("scene", sc.name),
        )
        for k in range(N_KEYFRAMES)
    ]
    _link(samples)
    t["sample"] += samples
    t["scene"].append(
        dict(
            token=token("scene", sc.name),
            log_token=log,
            nbr_samples=N_KEYFRAMES,
            first_sample_token=samples[0]["token"],
            last_sample_token=samples[-1]["token"],
            name=sc.name,
            description="fixture arc",
        )
    )
    for ch in ("LIDAR_TOP", "CAM_FRONT"):
        _write_channel(root, sc, t, ch, calib[ch])
    for tr in sc.tracks():
        _write_track(sc, t, tr)
    if can_bus and sc.can:
        _write_can(root, sc)


def _write_channel(root: Path, sc: Scene, t: dict[str, list[dict]], ch: str, calib: str) -> None:
    """Keyframes plus one non-keyframe sweep after each (whose pose is deliberately off)."""
    rows = []
    for k in range(N_KEYFRAMES):
        key = sc.lidar_us(k) if ch == "LIDAR_TOP" else sc.cam_us(k)
        for keyframe, utime in ((True, key), (False, key + 250_000)):
            tok = token("sd", sc.name, ch, k, keyframe)
            ts = sc.t(utime)
            x, y = sc.ego.xy(ts) if keyframe else (0.0, 0.0)
            t["ego_pose"].append(
                dict(
                    token=tok,
                    timestamp=utime,
                    rotation=yaw_quat(sc.ego.yaw(ts)),
                    translation=[x, y, sc.ego.z(ts)],
                )
            )
            folder = "samples" if keyframe else "sweeps"
            ext = "jpg" if ch.startswith("CAM") else "pcd.bin"
            fname = f"{folder}/{ch}/{LOGFILE}__{ch}__{utime}.{ext}"
            rows.append(
                dict(
                    token=tok,
                    sample_token=token("sample", sc.name, k),
                    ego_pose_token=tok,
                    calibrated_sensor_token=calib,
                    timestamp=utime,
                    fileformat=ext.split(".")[0],
                    is_key_frame=keyframe,
                    height=8 if ext == "jpg" else 0,
                    width=16 if ext == "jpg" else 0,
                    filename=fname,
                    prev="",
                    next="",
                )
            )
            if keyframe and ch == "CAM_FRONT":
                path = root / fname
                path.parent.mkdir(parents=True, exist_ok=True)
                Image.new("RGB", (16, 8), (20 * k % 256, len(sc.name) * 7, 90)).save(path, "JPEG")
    _link(rows)
    t["sample_data"] += rows


def _write_track(sc: Scene, t: dict[str, list[dict]], tr: Track) -> None:
    inst = token("inst", sc.name, tr.name)
    rows = []
    for k in tr.frames:
        x, y, yaw = tr.pose(sc.t(sc.lidar_us(k)))
        attrs = [token("attr", tr.attribute)] if tr.attribute else []
        rows.append(
            dict(
                token=token("ann", sc.name, tr.name, k),
                sample_token=token("sample", sc.name, k),
                instance_token=inst,
                visibility_token="4",
                attribute_tokens=attrs,
                translation=[x, y, 2.0],
                size=list(tr.size),
                rotation=yaw_quat(yaw),
                prev="",
                next="",
                num_lidar_pts=120,
                num_radar_pts=3,
            )
        )
    _link(rows)
    t["sample_annotation"] += rows
    t["instance"].append(
        dict(
            token=inst,
            category_token=token("cat", tr.category),
            nbr_annotations=len(rows),
            first_annotation_token=rows[0]["token"],
            last_annotation_token=rows[-1]["token"],
        )
    )


def _write_can(root: Path, sc: Scene) -> None:
    can = root / "can_bus"
    can.mkdir(parents=True, exist_ok=True)
    if sc.can == "feedback":  # 100 Hz on a grid from the scene start
        msgs = [
            dict(utime=sc.t0_us + 10_000 * i, value=sc.steering(0.01 * i)) for i in range(-20, 700)
        ]
        (can / f"{sc.name}_steeranglefeedback.json").write_text(json.dumps(msgs))
    else:  # 2 Hz, degrees, 3 ms after each keyframe
        msgs = []
        for k in range(N_KEYFRAMES):
            u = sc.lidar_us(k) + 3_000
            msgs.append(
                dict(
                    utime=u,
                    steering=math.degrees(sc.steering(sc.t(u))),
                    vehicle_speed=3.6 * sc.ego.speed(sc.t(u)),
                    yaw_rate=0.0,
                    gear_position=7,
                )
            )
        (can / f"{sc.name}_vehicle_monitor.json").write_text(json.dumps(msgs))
