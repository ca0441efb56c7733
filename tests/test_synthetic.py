"""Synthetic scenes: determinism, frames and signs, kinematic limits, cues."""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from r2dist.data.io import load_dataset
from r2dist.data.schema import Sample
from r2dist.data.synthetic import KINDS, generate_dataset, generate_sample
from r2dist.data.synthetic.generate import HISTORY_TIMES, simulate_kind
from r2dist.data.synthetic.geometry import Path as RefPath
from r2dist.data.synthetic.geometry import arc, turn_path
from r2dist.data.synthetic.vehicle import FRONT, LIMITS, MU, WHEELBASE, State, step
from r2dist.data.synthetic.world import T_START, Layout, Light, Scene

G = 9.81
DT = 0.5
PER_KIND = 4


def _hash_dir(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def by_kind() -> dict[str, list[Sample]]:
    out: dict[str, list[Sample]] = {}
    for k, kind in enumerate(KINDS):
        rngs = [np.random.default_rng([77, k, i]) for i in range(PER_KIND)]
        out[kind] = [generate_sample(rng, i, 32, kind=kind)[0] for i, rng in enumerate(rngs)]
    return out


def _all(by_kind: dict[str, list[Sample]]) -> list[Sample]:
    return [s for ss in by_kind.values() for s in ss]


def _track(s: Sample) -> np.ndarray:
    """Positions every 0.5 s from t = -2.5 to 3.0 (history, then the future)."""
    return np.vstack([[[h.x, h.y] for h in s.history], np.asarray(s.future)])


# ----------------------------------------------------------------------------- datasets


def test_same_seed_gives_identical_bytes_and_loads(tmp_path: Path) -> None:
    a = generate_dataset(tmp_path / "a", 14, seed=5)
    b = generate_dataset(tmp_path / "b", 14, seed=5)
    c = generate_dataset(tmp_path / "c", 14, seed=6)
    assert _hash_dir(a) == _hash_dir(b)
    assert _hash_dir(a) != _hash_dir(c)
    ds = load_dataset(a)
    assert len(ds) == 14
    assert {s.meta["scenario"] for s in ds} == set(KINDS)  # 12 kinds round-robin
    assert all(s.meta["source"] == "synthetic" for s in ds)
    assert ds.load_image(ds[0]).size == (112, 112)


def test_same_bytes_across_processes_and_hash_seeds(tmp_path: Path) -> None:
    """Two fresh interpreters with different PYTHONHASHSEED write the same files."""
    code = "import sys; from r2dist.data.synthetic import generate_dataset; generate_dataset(sys.argv[1], 6, seed=3)"
    for name, hash_seed in (("p1", "1"), ("p2", "987")):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        subprocess.run([sys.executable, "-c", code, str(tmp_path / name)], env=env, check=True)
    assert _hash_dir(tmp_path / "p1") == _hash_dir(tmp_path / "p2")


def test_current_state_at_origin_and_history_times(by_kind) -> None:
    for s in _all(by_kind):
        assert tuple(h.t for h in s.history) == HISTORY_TIMES
        cur = s.current
        assert (cur.x, cur.y, cur.heading) == (0.0, 0.0, 0.0)
        assert s.future.shape == (6, 2) and len(s.agents) == 6
        assert all(
            h.steering is not None and abs(h.steering) <= LIMITS.max_steer + 1e-9 for h in s.history
        )


# ----------------------------------------------------------------------------- frames and signs


def test_turn_signs(by_kind) -> None:
    for s in by_kind["left_turn"]:
        assert s.future[-1, 1] > 1.0 and s.meta["cues"]["command"] == "left"
    for s in by_kind["right_turn"]:
        assert s.future[-1, 1] < -1.0 and s.meta["cues"]["command"] == "right"


def test_lane_change_cues(by_kind) -> None:
    for side in ("left", "right"):
        for s in by_kind[f"lane_change_{side}"]:
            cues = s.meta["cues"]
            assert cues["command"] == side and cues["lane_change"] is True


def test_red_light_stops_before_line(by_kind) -> None:
    for s in by_kind["red_light_stop"]:
        cues = s.meta["cues"]
        assert cues["light"] in ("red", "yellow")
        assert s.future[:, 0].max() + FRONT <= cues["light_distance"] + 1e-6
        final_speed = np.linalg.norm(s.future[-1] - s.future[-2]) / DT
        assert final_speed < 0.3


def test_pedestrian_crossing_stops_before_crosswalk(by_kind) -> None:
    for s in by_kind["pedestrian_crossing"]:
        cues = s.meta["cues"]
        assert cues["pedestrian"] is True
        assert s.future[:, 0].max() + FRONT <= cues["pedestrian_distance"] + 1e-6
        d = cues["pedestrian_distance"]  # the crosswalk's near edge, 4 m wide
        on_crosswalk = [b for b in s.agents[0] if b[2] < 1.0 and d - 0.5 <= b[0] <= d + 4.5]
        assert on_crosswalk, s.id


@pytest.mark.parametrize("kind", ["lead_vehicle_slow", "lead_vehicle_stop", "stop_and_go"])
def test_lead_following_keeps_a_positive_gap(by_kind, kind: str) -> None:
    for s in by_kind[kind]:
        assert s.meta["cues"]["lead_gap"] > 0
        for k in range(6):
            ex, ey = s.future[k]
            ahead = [b for b in s.agents[k] if abs(b[1] - ey) < 1.8 and b[0] > ex]
            gap = min(b[0] - b[2] / 2 for b in ahead) - (ex + FRONT)
            assert gap > 0.5, (s.id, k, gap)


def test_accelerate_from_stop_speeds_up(by_kind) -> None:
    for s in by_kind["accelerate_from_stop"]:
        assert s.history[0].speed == 0.0
        v = np.linalg.norm(np.diff(np.vstack([[0.0, 0.0], s.future]), axis=0), axis=1) / DT
        assert v[-1] > s.speed + 1.0 and np.all(np.diff(v) > -1e-6)


def test_cues_have_the_documented_keys(by_kind) -> None:
    keys = {
        "command",
        "lane_change",
        "light",
        "light_distance",
        "lead_gap",
        "lead_speed",
        "lead_accel",
    }
    keys |= {"pedestrian", "pedestrian_distance", "speed_limit"}
    for s in _all(by_kind):
        cues = s.meta["cues"]
        assert set(cues) == keys
        assert cues["command"] in ("left", "right", "straight")
        assert cues["light"] in (None, "red", "yellow", "green")
        assert (cues["light"] is None) == (cues["light_distance"] is None)
        assert 0 < cues["speed_limit"] <= 20


# ----------------------------------------------------------------------------- kinematic limits


def test_futures_respect_kinematic_limits(by_kind) -> None:
    """Lateral acceleration <= mu g and bounded jerk, measured on the 0.5 s waypoints."""
    for s in _all(by_kind):
        pts = _track(s)
        seg = np.diff(pts, axis=0)
        v = np.linalg.norm(seg, axis=1) / DT  # 11 mean speeds, -2.5 ... 3.0 s
        # Third difference of arc length: a windowed mean of the true jerk.
        jerk = np.diff(v, n=2) / DT**2
        assert np.abs(jerk).max() <= LIMITS.max_jerk + 0.5, s.id
        heading = np.arctan2(seg[:, 1], seg[:, 0])
        moving = v > 1.0
        for k in range(len(v) - 1):
            if moving[k] and moving[k + 1]:
                dh = (heading[k + 1] - heading[k] + math.pi) % (2 * math.pi) - math.pi
                a_lat = 0.5 * (v[k] + v[k + 1]) * abs(dh) / DT
                assert a_lat <= MU * G, (s.id, k, a_lat)
        assert v.max() <= 21.0


def test_dense_simulation_respects_limits() -> None:
    rng = np.random.default_rng(11)
    for kind in ("left_turn", "right_turn", "lead_vehicle_stop", "lane_change_right"):
        _, trace = simulate_kind(rng, kind)
        e = trace.ego_array()
        jerk = np.abs(np.diff(e[:, 4])) / np.diff(trace.t)
        lat = np.abs(e[:, 3] ** 2 * np.tan(e[:, 5]) / WHEELBASE)
        assert jerk.max() <= LIMITS.max_jerk + 1e-6
        assert lat.max() <= LIMITS.max_lat_accel + 1e-6
        assert e[:, 4].min() >= -LIMITS.max_decel and e[:, 3].min() >= 0.0


@settings(max_examples=60, deadline=None)
@given(
    v=st.floats(0.0, 20.0),
    a=st.floats(-6.0, 3.0),
    delta=st.floats(-0.6, 0.6),
    cmds=st.lists(st.tuples(st.floats(-20, 20), st.floats(-1.5, 1.5)), min_size=1, max_size=30),
)
def test_vehicle_step_enforces_limits(v, a, delta, cmds) -> None:
    state = State(0.0, 0.0, 0.0, v, a, delta)
    for a_cmd, d_cmd in cmds:
        new = step(state, a_cmd, d_cmd, 0.05)
        assert new.v >= 0.0
        if new.v > 0.0:  # a stop may zero the acceleration at once
            assert abs(new.a - state.a) <= LIMITS.max_jerk * 0.05 + 1e-9
        assert abs(new.delta - state.delta) <= LIMITS.max_steer_rate * 0.05 + 1e-9
        assert (
            -LIMITS.max_decel - 1e-9 <= new.a <= LIMITS.max_accel + 1e-9
            or abs(new.a - state.a) < 0.26
        )
        state = new


def test_vehicle_step_hand_computed() -> None:
    s = State(0.0, 0.0, 0.0, 10.0, 0.0, 0.0)
    s1 = step(s, 0.0, 0.0, 0.1)
    assert s1.x == pytest.approx(1.0) and s1.y == 0.0
    s2 = step(s, 3.0, 0.0, 0.1)  # jerk-limited: 5 m/s^3 * 0.1 s
    assert s2.a == pytest.approx(0.5)
    # Constant steering at low speed: a circle of radius L / tan(delta).
    delta = math.atan(WHEELBASE / 10.0)
    c = State(0.0, 0.0, 0.0, 5.0, 0.0, delta)
    for _ in range(200):
        c = step(c, 0.0, delta, 0.01)
    assert math.hypot(c.x - 0.0, c.y - 10.0) == pytest.approx(10.0, abs=1e-3)


def test_path_geometry() -> None:
    p = RefPath.from_points(arc(0.0, 0.0, 0.0, 10.0, math.pi / 2))
    assert np.allclose(p.curvature[1:-1], 0.1, rtol=1e-3)
    s, lat = p.project(5.0, 5.0)  # inside the left-turning arc: to the left
    assert lat > 0 and 0 < s < p.length
    t = turn_path(-1.75, 0.0, 30.0, 8.0, left=False)
    assert t.xy[-1, 1] < -100 and np.all(t.curvature <= 1e-9)


def test_scene_rejects_events_after_t0() -> None:
    path = turn_path(-1.75, 0.0, 50.0, 8.0, left=True)
    with pytest.raises(ValueError, match="after t = 0"):
        Scene(
            "red_light_stop",
            Layout(),
            Light(40.0, ((T_START, "green"), (0.5, "red"))),
            path,
            5.0,
            10.0,
            "straight",
        )


# ----------------------------------------------------------------------------- tools


def _tool(name: str):
    path = Path(__file__).resolve().parents[1] / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_make_synthetic_and_inspect(tmp_path: Path, capsys) -> None:
    out = tmp_path / "ds"
    argv = ["--out", str(out), "--n", "12", "--seed", "2", "--image-size", "48", "--no-progress"]
    assert _tool("make_synthetic").main(argv) == 0
    printed = capsys.readouterr().out
    assert "wrote 12 samples" in printed and "left_turn" in printed
    png = tmp_path / "grid.png"
    assert _tool("inspect_dataset").main([str(out), "--out", str(png), "--n", "4"]) == 0
    printed = capsys.readouterr().out
    assert "current speed (m/s)" in printed and "max path curvature" in printed
    assert png.stat().st_size > 10_000


def test_inspect_reports_a_bad_row_in_one_line(tmp_path: Path, capsys) -> None:
    out = generate_dataset(tmp_path / "ds", 2, seed=0, image_size=32)
    lines = (out / "samples.jsonl").read_text().splitlines()
    lines[1] = lines[1].replace('"future":[[', '"future":[[NaN,0.0],[', 1)  # now 7 waypoints
    (out / "samples.jsonl").write_text("\n".join(lines) + "\n")
    assert _tool("inspect_dataset").main([str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err
    assert f"{out / 'samples.jsonl'}:2: field 'future': expected 6 waypoints, got 7" in err


def test_a_split_another_run_renamed_in_first_is_used_and_the_copy_dropped(tmp_path, monkeypatch) -> None:
    """Two sweep trials generating the same split at once: the loser's rename fails on
    the winner's directory, and it must use that one, not fail the trial."""
    import r2dist.data.synthetic as synthetic
    from r2dist.train.prepare import synthetic_split

    real = synthetic.generate_dataset
    winner: list[Path] = []

    def raced(out: Path, n: int, seed: int, **kwargs) -> None:
        real(out, n, seed, **kwargs)
        final = out.with_name(out.name.rsplit(".tmp", 1)[0])
        real(final, n, seed, **kwargs)  # the other trial finishes first
        winner.append(final)

    monkeypatch.setattr(synthetic, "generate_dataset", raced)
    got = synthetic_split(tmp_path, 3, 7, 64)
    assert winner == [got] and len(load_dataset(got).samples) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == [got.name]  # no .tmp copy left
