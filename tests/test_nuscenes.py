"""nuScenes conversion against a fabricated dataroot with closed-form ground truth.

The ego drives arcs from a start yaw far from 0, so a wrong frame, sign,
rotation direction or width/length swap moves numbers by metres, not by the
tolerances used here.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from nuscenes_fixture import (
    LEAD_GAP,
    N_KEYFRAMES,
    PED_AT,
    Scene,
    default_scenes,
    make_dataroot,
    token,
    yaw_quat,
)

from r2dist.data.io import load_dataset
from r2dist.data.nuscenes import TABLE_NAMES, NuScenesError, convert, load_tables
from r2dist.data.nuscenes.convert import build_sample, scene_keyframes
from r2dist.data.nuscenes.frames import EgoFrame, quat_to_matrix
from r2dist.data.nuscenes.splits import MINI_TRAIN, MINI_VAL, TRAINVAL_VAL, split_scene_names
from r2dist.data.schema import Sample
from r2dist.driving.kinematics import wrap_angle

TOOL = Path(__file__).resolve().parents[1] / "tools" / "convert_nuscenes.py"
FIRST, LAST = 2, N_KEYFRAMES - 7  # keyframes with 3 history points and a 3 s future


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Scene]]:
    root = tmp_path_factory.mktemp("nuscenes")
    return root, make_dataroot(root)


@pytest.fixture(scope="module")
def converted(dataroot, tmp_path_factory) -> dict[str, tuple[list[Sample], object, Path]]:
    root, _ = dataroot
    out = {}
    for split in ("train", "val"):
        d = tmp_path_factory.mktemp(split)
        stats = convert(root, "v1.0-mini", split, d)
        out[split] = (load_dataset(d).samples, stats, d)
    return out


def located(dataroot, samples: list[Sample]) -> list[tuple[Sample, Scene, int]]:
    """Each sample with its fixture scene and keyframe index."""
    where = {token("sample", sc.name, k): (sc, k) for sc in dataroot[1] for k in range(20)}
    return [(s, *where[s.meta["sample_token"]]) for s in samples]


def all_samples(dataroot, converted) -> list[tuple[Sample, Scene, int]]:
    return located(dataroot, converted["train"][0] + converted["val"][0])


def lidar_t(sc: Scene, k: int) -> float:
    return sc.t(sc.lidar_us(k))


def test_future_matches_the_arc_in_the_current_ego_frame(dataroot, converted):
    for s, sc, i in all_samples(dataroot, converted):
        ti = lidar_t(sc, i)
        want = [sc.ego.to_ego(ti, sc.ego.xy(lidar_t(sc, i + k))) for k in range(1, 7)]
        np.testing.assert_allclose(s.future, want, atol=1e-6, rtol=0)
        assert np.all(np.diff(s.future[:, 0]) >= 0)  # scene-0103 stops at t = 5 s
        if sc.name == "scene-0061":  # left curve: y > 0 and growing
            assert np.all(s.future[:, 1] > 0) and np.all(np.diff(s.future[:, 1]) > 0)
            assert s.future[-1, 1] > 2.0
        if sc.name == "scene-0553":  # right curve
            assert np.all(s.future[:, 1] < 0) and np.all(np.diff(s.future[:, 1]) < 0)


def test_history_positions_times_and_headings(dataroot, converted):
    for s, sc, i in all_samples(dataroot, converted):
        ti = lidar_t(sc, i)
        ks = range(max(0, i - 5), i + 1)
        assert len(s.history) == len(ks) == min(6, i + 1)
        for state, k in zip(s.history, ks, strict=True):
            assert state.t == pytest.approx((sc.lidar_us(k) - sc.lidar_us(i)) * 1e-6, abs=1e-9)
            x, y = sc.ego.to_ego(ti, sc.ego.xy(lidar_t(sc, k)))
            assert (state.x, state.y) == pytest.approx((x, y), abs=1e-6)
            dyaw = sc.ego.yaw(lidar_t(sc, k)) - sc.ego.yaw(ti)
            assert state.heading == pytest.approx(dyaw, abs=1e-9)
        assert all(st.x < 0 for st in s.history[:-1])
        cur = s.history[-1]
        assert (cur.t, cur.x, cur.y, cur.heading) == (0.0, 0.0, 0.0, 0.0)


def analytic_accel(sc: Scene, t: float, t_ref: float) -> tuple[float, float]:
    """Tangential + centripetal acceleration at t, in the ego frame at t_ref."""
    psi = sc.ego.yaw(t) - sc.ego.yaw(t_ref)
    v = sc.ego.speed(t)
    an = 0.0 if math.isinf(sc.ego.radius) else v * v / sc.ego.radius
    at = sc.ego.accel
    return at * math.cos(psi) - an * math.sin(psi), at * math.sin(psi) + an * math.cos(psi)


def test_speed_and_acceleration_match_the_analytic_motion(dataroot, converted):
    checked_curve = checked_line = 0
    for s, sc, i in all_samples(dataroot, converted):
        ti = lidar_t(sc, i)
        for state, k in zip(s.history, range(max(0, i - 5), i + 1), strict=True):
            tk = lidar_t(sc, k)
            ax, ay = analytic_accel(sc, tk, ti)
            if math.isinf(sc.ego.radius):  # a quadratic path: 3-point differences are exact
                tol_v = tol_a = 1e-6
                checked_line += 1
            else:  # quadratic fits to an arc over 0.5 s steps (measured: 0.016, 0.19)
                tol_v, tol_a = 0.03, 0.25
                checked_curve += 1
            assert state.speed == pytest.approx(sc.ego.speed(tk), abs=tol_v)
            assert state.accel == pytest.approx((ax, ay), abs=tol_a)
        if sc.name == "scene-0061":  # left curve: centripetal acceleration points left
            assert s.history[-1].accel[1] > 0.3  # v^2/R >= 0.58
        if sc.name == "scene-0553":
            assert s.history[-1].accel[1] < -0.3
    assert checked_curve > 20 and checked_line > 10


def test_agent_boxes_in_the_current_frame(dataroot, converted):
    for s, sc, i in all_samples(dataroot, converted):
        ti = lidar_t(sc, i)
        tracks = {tr.name: tr for tr in sc.tracks()}
        for k in range(1, 7):
            boxes = s.agents_array(k - 1)
            tk = lidar_t(sc, i + k)
            expect = []
            for name in ("lead", "truck", "ped"):  # the cone is not an agent
                tr = tracks[name]
                if i + k in tr.frames:
                    gx, gy, gyaw = tr.pose(tk)
                    x, y = sc.ego.to_ego(ti, (gx, gy))
                    w, length, _ = tr.size
                    yaw = wrap_angle(gyaw - sc.ego.yaw(ti))
                    expect.append((x, y, length, w, yaw))
            assert len(boxes) == len(expect)
            np.testing.assert_allclose(boxes, expect, atol=1e-6, rtol=0)
        lead = s.agents_array(0)[0]
        assert (lead[2], lead[3]) == (4.6, 1.8)  # nuScenes size is [w, l, h]


def test_lead_sits_on_the_arc_at_its_known_offset(dataroot, converted):
    """At t = 0 the lead is LEAD_GAP of arc ahead: chord (R sin(g/R), R (1 - cos(g/R)))."""
    for s, sc, i in all_samples(dataroot, converted):
        r = sc.ego.radius
        gap = LEAD_GAP if math.isinf(r) else r * math.sin(LEAD_GAP / r)
        cues = s.meta["cues"]
        assert cues["lead_gap"] == pytest.approx(gap, abs=1e-6)
        prev, now = lidar_t(sc, i - 1), lidar_t(sc, i)
        chord = np.hypot(*np.subtract(sc.ego.xy(now, LEAD_GAP), sc.ego.xy(prev, LEAD_GAP)))
        assert cues["lead_speed"] == pytest.approx(chord / (now - prev), abs=1e-6)
        assert cues["light"] is None and cues["speed_limit"] is None


def test_pedestrian_cue_and_labels(dataroot, converted):
    by_key = {(sc.name, i): s for s, sc, i in all_samples(dataroot, converted)}
    k, px, py = PED_AT
    for name in ("scene-0061", "scene-0553", "scene-0103", "scene-0916"):
        cues = by_key[(name, k)].meta["cues"]
        assert cues["pedestrian"] is True
        assert cues["pedestrian_distance"] == pytest.approx(math.hypot(px, py), abs=1e-6)
        assert by_key[(name, FIRST)].meta["cues"]["pedestrian"] is False  # 3 s away: > 15 m
    assert {by_key[("scene-0061", i)].meta["cues"]["command"] for i in (2, 6)} == {"left"}
    assert by_key[("scene-0553", 6)].meta["cues"]["command"] == "right"
    assert by_key[("scene-0916", 2)].meta["cues"]["command"] == "straight"
    assert by_key[("scene-0061", 6)].meta["scenario"] == "left_turn"
    assert by_key[("scene-0553", 6)].meta["scenario"] == "right_turn"
    assert by_key[("scene-0916", 2)].meta["scenario"] == "accelerate"
    assert by_key[("scene-0103", 6)].meta["scenario"] == "stop"  # stops at t = 5 s
    s = by_key[("scene-0103", 2)]
    assert s.meta["source"] == "nuscenes" and s.meta["scene"] == "scene-0103" and s.cot is None
    assert s.meta["ego_box"] == [4.084, 1.85]  # the car the collision metric boxes


def test_inputs_use_no_future_keyframe(dataroot):
    """Moving every pose and box after keyframe i changes the future, not history or cues."""
    db = load_tables(dataroot[0], "v1.0-mini")
    scene = db.scenes_by_name["scene-0061"]
    i = 4
    before = build_sample(db, scene_keyframes(db, scene, "LIDAR_TOP"), i, "scene-0061", None)
    for k in range(i + 1, N_KEYFRAMES):
        for ch in ("LIDAR_TOP", "CAM_FRONT"):
            db.tables["ego_pose"][token("sd", "scene-0061", ch, k, True)]["translation"][1] += 3.0
        for ann in db.annotations_by_sample[token("sample", "scene-0061", k)]:
            ann["translation"][0] += 5.0
    after = build_sample(db, scene_keyframes(db, scene, "LIDAR_TOP"), i, "scene-0061", None)
    assert after.history == before.history
    cues = {k: v for k, v in after.meta["cues"].items() if k != "command"}
    assert cues == {k: v for k, v in before.meta["cues"].items() if k != "command"}
    assert not np.allclose(after.future, before.future)


def test_mini_splits_select_their_scenes(converted):
    train = {s.meta["scene"] for s in converted["train"][0]}
    val = {s.meta["scene"] for s in converted["val"][0]}
    assert train == {"scene-0061", "scene-0553"} and val == {"scene-0103", "scene-0916"}
    assert set(MINI_TRAIN) >= train and set(MINI_VAL) >= val


def test_scene_ends_and_starts_are_skipped_and_counted(dataroot, converted):
    for split, n_scenes in (("train", 2), ("val", 2)):
        samples, stats, _ = converted[split]
        assert stats.scenes == n_scenes and stats.keyframes == n_scenes * N_KEYFRAMES
        assert stats.skipped_no_future == 6 * n_scenes
        assert stats.skipped_short_history == FIRST * n_scenes
        assert stats.written == len(samples) == n_scenes * (LAST - FIRST + 1)
    kept = {i for _, _, i in all_samples(dataroot, converted)}
    assert kept == set(range(FIRST, LAST + 1))


def test_min_history_and_limit(dataroot, tmp_path):
    root, _ = dataroot
    stats = convert(root, "v1.0-mini", "train", tmp_path / "a", min_history=6)
    assert stats.written == 2 * (LAST - 5 + 1) and stats.skipped_short_history == 2 * 5
    assert all(len(s.history) == 6 for s in load_dataset(tmp_path / "a"))
    assert convert(root, "v1.0-mini", "train", tmp_path / "b", limit=3).written == 3
    assert len(load_dataset(tmp_path / "b")) == 3


def test_images_are_the_cam_front_keyframes_byte_for_byte(dataroot, converted):
    root, _ = dataroot
    samples, _, out = converted["train"]
    for s, sc, i in located(dataroot, samples):
        src = next((root / "samples" / "CAM_FRONT").glob(f"*__{sc.cam_us(i)}.jpg"))
        assert (out / s.image).read_bytes() == src.read_bytes()


def test_pose_channel_cam_front_uses_the_camera_timestamps(dataroot, tmp_path):
    root, _ = dataroot
    convert(root, "v1.0-mini", "train", tmp_path, pose_channel="CAM_FRONT")
    for s, sc, i in located(dataroot, load_dataset(tmp_path).samples):
        ti = sc.t(sc.cam_us(i))
        want = [sc.ego.to_ego(ti, sc.ego.xy(sc.t(sc.cam_us(i + k)))) for k in range(1, 7)]
        np.testing.assert_allclose(s.future, want, atol=1e-6, rtol=0)


def test_steering_from_can_bus_and_null_without_it(dataroot, converted, tmp_path):
    for s, sc, i in all_samples(dataroot, converted):
        for state, k in zip(s.history, range(max(0, i - 5), i + 1), strict=True):
            if sc.can == "feedback":  # radians, positive = left, nearest 100 Hz message
                assert state.steering == pytest.approx(sc.steering(lidar_t(sc, k)), abs=1e-3)
            elif sc.can == "monitor":  # degrees in the file
                want = sc.steering(sc.t(sc.lidar_us(k) + 3_000))
                assert state.steering == pytest.approx(want, abs=1e-9) and want < 0
            else:
                assert state.steering is None
    root = tmp_path / "no_can"
    make_dataroot(root, can_bus=False)
    convert(root, "v1.0-mini", "train", tmp_path / "out")
    assert all(st.steering is None for s in load_dataset(tmp_path / "out") for st in s.history)


def test_trainval_val_list_and_train_complement(tmp_path):
    assert len(TRAINVAL_VAL) == len(set(TRAINVAL_VAL)) == 150
    assert TRAINVAL_VAL[0] == "scene-0003" and TRAINVAL_VAL[-1] == "scene-1073"
    # mini scenes come from trainval: these four are official val scenes, scene-0061 is train
    assert {"scene-0103", "scene-0916", "scene-0553", "scene-0796"} <= set(TRAINVAL_VAL)
    assert "scene-0061" not in TRAINVAL_VAL
    names = ("scene-0001", "scene-0003", "scene-0012", "scene-1110")
    make_dataroot(tmp_path, "v1.0-trainval", default_scenes(names))
    db = load_tables(tmp_path, "v1.0-trainval")
    assert split_scene_names("v1.0-trainval", "val", db.scenes_by_name) == list(names[1:3])
    assert split_scene_names("v1.0-trainval", "train", db.scenes_by_name) == [names[0], names[3]]
    with pytest.raises(NuScenesError, match="mini_val"):
        split_scene_names("v1.0-mini", "val", db.scenes_by_name)
    with pytest.raises(NuScenesError, match="unknown split"):
        split_scene_names("v1.0-mini", "test", db.scenes_by_name)


@pytest.mark.parametrize("table", ["visibility", "sample_annotation", "ego_pose"])
def test_missing_table_is_named(dataroot, tmp_path, table):
    make_dataroot(tmp_path)
    path = tmp_path / "v1.0-mini" / f"{table}.json"
    path.unlink()
    with pytest.raises(NuScenesError, match=f"missing table '{table}'") as e:
        load_tables(tmp_path, "v1.0-mini")
    assert str(path) in str(e.value)
    assert len(TABLE_NAMES) == 13


def test_missing_version_dir(dataroot):
    with pytest.raises(NuScenesError, match="missing version directory"):
        load_tables(dataroot[0], "v1.0-trainval")


def run_tool(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True)


def test_cli_errors_are_one_line_exit_2(dataroot, tmp_path):
    make_dataroot(tmp_path / "root")
    (tmp_path / "root" / "v1.0-mini" / "scene.json").unlink()
    base = ["--version", "v1.0-mini", "--out", str(tmp_path / "out")]
    cases = [
        (["--dataroot", str(tmp_path / "root"), "--split", "train"], "missing table 'scene'"),
        (["--dataroot", str(dataroot[0]), "--split", "test"], "invalid choice: 'test'"),
        (["--dataroot", str(tmp_path / "nowhere"), "--split", "val"], "missing version directory"),
    ]
    for args, msg in cases:
        r = run_tool(*args, *base)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and msg in lines[0] and "Traceback" not in r.stderr


def test_cli_converts_and_reports_counts(dataroot, tmp_path, capsys):
    from importlib.util import module_from_spec, spec_from_file_location

    spec = spec_from_file_location("convert_nuscenes", TOOL)
    tool = module_from_spec(spec)
    spec.loader.exec_module(tool)
    out = tmp_path / "out"
    argv = ["--dataroot", str(dataroot[0]), "--version", "v1.0-mini", "--split", "val"]
    assert tool.main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "written 10" in text and "without a full 3 s future 12" in text
    rows = [json.loads(line) for line in (out / "samples.jsonl").read_text().splitlines()]
    assert len(rows) == 10 and rows[0]["meta"]["source"] == "nuscenes"


@given(
    yaw0=st.floats(-math.pi, math.pi),
    yaw=st.floats(-math.pi, math.pi),
    x=st.floats(-500, 500),
    y=st.floats(-500, 500),
)
def test_ego_frame_inverts_the_pose(yaw0, yaw, x, y):
    frame = EgoFrame([100.0, -40.0, 2.0], yaw_quat(yaw0))
    c, s = math.cos(yaw0), math.sin(yaw0)
    gx, gy = 100.0 + c * x - s * y, -40.0 + s * x + c * y  # the local (x, y) placed globally
    assert frame.xy([gx, gy, 7.0]) == pytest.approx((x, y), abs=1e-9)
    assert abs(wrap_angle(frame.yaw(yaw_quat(yaw)) - (yaw - yaw0))) < 1e-9
    r = quat_to_matrix([0.9, 0.1, -0.3, 0.2])
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
