"""Kinematics, boxes, L2/collision protocols and feasibility (r2dist.driving)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from r2dist.driving import kinematics as kin
from r2dist.driving.boxes import box_corners, boxes_overlap
from r2dist.driving.feasibility import FeasibilityLimits, violations
from r2dist.driving.metrics import (
    AgentBoxes,
    collision_by_protocol,
    collision_flags,
    ego_boxes,
    l2_by_protocol,
    l2_errors,
)

EPS = 0.05
T = np.arange(1, 7) * 0.5


def line(speeds: list[float]) -> np.ndarray:
    """[1, 6, 2] straight trajectory along +x with the given segment speeds."""
    x = np.cumsum(np.asarray(speeds, dtype=np.float64) * 0.5)
    return np.stack([x, np.zeros(6)], axis=1)[None]


def circle(radius: float, speed: float) -> np.ndarray:
    """[1, 6, 2] points on a left turn of ``radius`` driven at ``speed`` from heading 0."""
    phi = speed * T / radius
    return np.stack([radius * np.sin(phi), radius * (1 - np.cos(phi))], axis=1)[None]


# --------------------------------------------------------------------------- kinematics


def test_wrap_angle_half_open_interval() -> None:
    a = np.array([0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 1.5 * math.pi])
    np.testing.assert_allclose(
        kin.wrap_angle(a), [0, math.pi, math.pi, math.pi, math.pi, -0.5 * math.pi]
    )


def test_headings_carry_over_short_segments() -> None:
    # segments: (0.01, 0.01) short -> carries theta_0 = 0; (1, 1) -> pi/4;
    # (0, 0.02) short -> carries pi/4; (-1, 0) -> pi; (0, -1) -> -pi/2; (0, 0) -> -pi/2
    traj = np.array(
        [[[0.01, 0.01], [1.01, 1.01], [1.01, 1.03], [0.01, 1.03], [0.01, 0.03], [0.01, 0.03]]]
    )
    expected = [0, math.pi / 4, math.pi / 4, math.pi, -math.pi / 2, -math.pi / 2]
    np.testing.assert_allclose(kin.headings(traj, EPS)[0], expected)
    # heading changes wrap: pi -> -pi/2 is -3pi/2, wrapped to +pi/2
    np.testing.assert_allclose(
        kin.heading_changes(traj, EPS)[0], [0, math.pi / 4, 0, 3 * math.pi / 4, math.pi / 2, 0]
    )


def test_bicycle_steering_hand_value_and_carry() -> None:
    # segment 1 (2, 2) leaves the initial tangent by dtheta = pi/4 over half its length
    # ds / 2 = sqrt 2: delta = atan(2.588 (pi/4) / 1.414) = 0.9629 (the vertex curvature);
    # segment 2 (0, 0.01) is short: carries 0.9629; segment 3 (2, 2) turns 0 from pi/4: 0
    traj = np.array([[[2, 2], [2, 2.01], [4, 4.01], [6, 6.01], [8, 8.01], [10, 10.01]]])
    delta = kin.bicycle_steering(traj, 2.588, EPS)[0]
    first = math.atan(2.588 * (math.pi / 4) / math.sqrt(2))
    np.testing.assert_allclose(delta[:3], [first, first, 0.0], atol=1e-12)


def test_constant_braking_has_exact_accel_and_no_jerk() -> None:
    # x(t) = 10 t - 1.5 t^2: v_k is the true speed at the segment midpoint, so
    # a_1 = (v_1 - v_0) / (dt/2) = (9.25 - 10) / 0.25 = -3 and every a_k = -3.
    x = 10 * T - 1.5 * T**2
    traj = np.stack([x, np.zeros(6)], axis=1)[None]
    np.testing.assert_allclose(kin.longitudinal_accel(traj, np.array([10.0])), -3.0)
    np.testing.assert_allclose(kin.jerk(traj, np.array([10.0])), 0.0, atol=1e-9)
    assert not violations(traj, np.array([10.0]), 2.588, EPS)["jerk"][0]


def test_vertex_curvature_on_a_circle() -> None:
    # chords span phi = v dt / R = 0.35 rad: kappa = phi / (2 R sin(phi/2)) at every vertex
    kappa = kin.vertex_curvature(circle(20.0, 14.0), EPS)[0]
    phi = 14.0 * 0.5 / 20.0
    np.testing.assert_allclose(kappa, phi / (2 * 20.0 * math.sin(phi / 2)))
    assert kappa[0] * 20.0 == pytest.approx(1.0, rel=(phi / 2) ** 2 / 6 * 1.01)


# --------------------------------------------------------------------------- feasibility


@pytest.mark.parametrize(
    ("traj", "v0", "expected"),
    [
        (line([10] * 6), 10.0, (False, False, False)),
        # 14 m/s on R = 20 m: v^2 / R = 9.8 > 0.8 * 9.81 = 7.848; R > 4.58 m
        (circle(20.0, 14.0), 14.0, (True, False, False)),
        # 2 m/s on R = 4 m: v^2 / R = 1; R < 2.588 / sin(0.6) = 4.58 m
        (circle(4.0, 2.0), 2.0, (False, True, False)),
        # the same turn at 0.5 m/s: below min_speed = 1 m/s, not judged
        (circle(4.0, 0.5), 0.5, (False, False, False)),
        # speeds 10,10,10,8,6,4: a = 0,0,0,-4,-4,-4, jerk at k = 4 is -4 / 0.5 = -8
        (line([10, 10, 10, 8, 6, 4]), 10.0, (False, False, True)),
    ],
)
def test_feasibility_cases(traj: np.ndarray, v0: float, expected: tuple[bool, ...]) -> None:
    flags = violations(traj, np.array([v0]), 2.588, EPS)
    assert (flags["lateral_accel"][0], flags["turning_radius"][0], flags["jerk"][0]) == expected


def test_feasibility_limits_are_configurable() -> None:
    assert FeasibilityLimits().min_radius(2.588) == pytest.approx(2.588 / math.sin(0.6))
    loose = FeasibilityLimits(mu=1.2)  # 1.2 * 9.81 = 11.8 > 9.8
    assert not violations(circle(20.0, 14.0), np.array([14.0]), 2.588, EPS, loose)["lateral_accel"][
        0
    ]


# --------------------------------------------------------------------------- L2 protocols


def test_l2_errors() -> None:
    pred = np.zeros((1, 6, 2))
    gt = np.array([[[3, 4]] * 6], dtype=np.float64)
    np.testing.assert_allclose(l2_errors(pred, gt), 5.0)


def test_l2_protocols_on_linear_errors() -> None:
    d = np.arange(1.0, 7.0)  # d_k = k
    # stp3: 1s = mean(1, 2) = 1.5, 2s = mean(1..4) = 2.5, 3s = mean(1..6) = 3.5, avg 2.5
    assert l2_by_protocol(d, "stp3") == pytest.approx(
        {"l2_1s": 1.5, "l2_2s": 2.5, "l2_3s": 3.5, "l2_avg": 2.5}
    )
    # uniad: d_2, d_4, d_6 = 2, 4, 6, avg 4
    assert l2_by_protocol(d, "uniad") == pytest.approx(
        {"l2_1s": 2.0, "l2_2s": 4.0, "l2_3s": 6.0, "l2_avg": 4.0}
    )
    # autodrive_r2: a_1 = 1, a_2 = (1+2)/2 = 1.5, a_3 = (1+1.5+3)/3 = 11/6,
    # a_4 = (1+1.5+11/6+4)/4 = 25/12, a_5 = (77/12+5)/5 = 137/60, a_6 = (137/60+77/12+6)/6 = 2.45
    # 1s = (1+1.5)/2 = 1.25; 2s = (77/12)/4 = 77/48; 3s = (77/12+137/60+2.45)/6 = 11.15/6
    r2 = l2_by_protocol(d, "autodrive_r2")
    expected = [1.25, 77 / 48, 11.15 / 6]
    assert [r2["l2_1s"], r2["l2_2s"], r2["l2_3s"]] == pytest.approx(expected)
    assert r2["l2_avg"] == pytest.approx(sum(expected) / 3)
    # docs/method.md §5: about 0.83 / 0.64 / 0.53 of stp3 for linearly growing errors
    assert [r2["l2_1s"] / 1.5, r2["l2_2s"] / 2.5, r2["l2_3s"] / 3.5] == pytest.approx(
        [0.83, 0.64, 0.53], abs=0.005
    )
    with pytest.raises(ValueError, match="unknown protocol 'vad'"):
        l2_by_protocol(d, "vad")


def test_collision_protocols() -> None:
    rates = np.array([0.0, 10.0, 0.0, 20.0, 0.0, 30.0])  # percent per step
    # stp3: 1s = (0+10)/2 = 5, 2s = 30/4 = 7.5, 3s = 60/6 = 10, avg 22.5/3 = 7.5
    assert collision_by_protocol(rates, "stp3") == pytest.approx(
        {"collision_1s": 5.0, "collision_2s": 7.5, "collision_3s": 10.0, "collision_avg": 7.5}
    )
    # uniad: the rates at steps 2, 4, 6: 10, 20, 30, avg 20
    assert collision_by_protocol(rates, "uniad") == pytest.approx(
        {"collision_1s": 10.0, "collision_2s": 20.0, "collision_3s": 30.0, "collision_avg": 20.0}
    )
    with pytest.raises(ValueError, match="no collision metric"):
        collision_by_protocol(rates, "autodrive_r2")


# --------------------------------------------------------------------------- collision


def test_collision_flags_scenario() -> None:
    traj = line([4] * 6)  # waypoints at x = 2, 4, ..., 12, heading 0
    agents = AgentBoxes.from_samples(
        [
            (
                (),
                ((30.0, 0.0, 4.0, 2.0, 0.0),),  # far ahead of waypoint 2 (x = 4)
                ((6.0, 2.0, 4.0, 1.8, 0.0),),  # beside waypoint 3: gap 2 - 0.925 - 0.9 = 0.175
                ((10.0, 0.0, 4.0, 1.8, 0.0),),  # 2 m ahead of waypoint 4 (x = 8): overlaps
                ((10.0, 1.5, 1.0, 1.0, math.pi / 4),),  # diamond touching the ego's left side
                (),
            )
        ]
    )
    # step 5: ego spans y <= 0.925; the diamond's lowest corner is 1.5 - 0.707 = 0.793 -> hit
    flags = collision_flags(traj, agents, EPS)
    assert flags.tolist() == [[False, False, False, True, True, False]]


def test_ego_box_turns_with_the_segment() -> None:
    # Driving left: p_1 = (0, 2), heading pi/2, so the 4.084 m length lies along y and
    # the ego spans x in [-0.925, 0.925]. A 1 m box centred at x = 1.5 spans [1, 2]:
    # no overlap; an unrotated ego (x in [-2.042, 2.042]) would hit it.
    traj = np.zeros((1, 6, 2))
    traj[0, :, 1] = 2.0 * np.arange(1, 7)
    np.testing.assert_allclose(ego_boxes(traj, EPS)[0, 0], [0, 2, 4.084, 1.85, math.pi / 2])
    box = (1.5, 2.0, 1.0, 1.0, 0.0)
    agents = AgentBoxes.from_samples([((box,), (), (), (), (), ())])
    assert not collision_flags(traj, agents, EPS).any()
    unrotated = np.array([0, 2, 4.084, 1.85, 0.0])
    assert boxes_overlap(unrotated, np.array(box))


def test_agent_steps_must_be_six() -> None:
    with pytest.raises(ValueError, match="row 0: expected 6 agent steps, got 2"):
        AgentBoxes.from_samples([((), ())])
    empty = AgentBoxes.from_samples([tuple(() for _ in range(6))])
    assert not collision_flags(np.zeros((1, 6, 2)), empty, EPS).any()


def test_box_corners() -> None:
    corners = box_corners(np.array([1.0, 2.0, 4.0, 2.0, math.pi / 2]))
    # length along +y: front-left corner is (1 - 1, 2 + 2)
    np.testing.assert_allclose(corners, [[0, 4], [0, 0], [2, 0], [2, 4]], atol=1e-12)
    assert Polygon(corners).area == pytest.approx(8.0)


box = st.tuples(
    st.floats(-6, 6), st.floats(-6, 6), st.floats(0.2, 6), st.floats(0.2, 6), st.floats(-7, 7)
)


@settings(max_examples=400, deadline=None)
@given(box, box)
def test_box_overlap_matches_shapely(a, b) -> None:
    pa, pb = Polygon(box_corners(np.array(a))), Polygon(box_corners(np.array(b)))
    # Skip near-tangent pairs, where either answer is right within rounding.
    if pa.distance(pb) < 1e-9 and pa.intersection(pb).area < 1e-9:
        return
    assert bool(boxes_overlap(np.array(a), np.array(b))) == pa.intersects(pb)
    assert bool(boxes_overlap(np.array(b), np.array(a))) == pa.intersects(pb)


def test_the_ego_box_is_the_datasets_and_old_datasets_get_the_nuscenes_one() -> None:
    from r2dist.driving.vehicle import NUSCENES_EGO, EgoBox, dataset_ego_box, ego_box

    assert ego_box({}) == NUSCENES_EGO == (4.084, 1.85)  # written before the box was recorded
    assert ego_box({"ego_box": [4.588, 1.9]}) == EgoBox(4.588, 1.9)
    with pytest.raises(ValueError, match=r"meta.ego_box: expected \[length, width\]"):
        ego_box({"ego_box": [4.5]})
    with pytest.raises(ValueError, match="different ego boxes"):
        dataset_ego_box([{}, {"ego_box": [4.588, 1.9]}])
    # A box 1 m longer reaches an agent 1 m further ahead of waypoint 1 (x = 2).
    traj = np.zeros((1, 6, 2))
    traj[0, :, 0] = 2.0 * np.arange(1, 7)
    ahead = AgentBoxes.from_samples([(((5.5, 0.0, 2.0, 1.0, 0.0),), (), (), (), (), ())])
    assert not collision_flags(traj, ahead, EPS)[0, 0]  # nuScenes front at 4.042 < 4.5
    assert collision_flags(traj, ahead, EPS, EgoBox(5.1, 1.85))[0, 0]  # front at 4.55


def test_synthetic_and_nuscenes_samples_record_their_car() -> None:
    from r2dist.data.synthetic.generate import generate_sample
    from r2dist.data.synthetic.vehicle import EGO_LENGTH, EGO_WIDTH
    from r2dist.driving.vehicle import ego_box

    sample, _ = generate_sample(np.random.default_rng(0), 0, image_size=16)
    assert ego_box(sample.meta) == (EGO_LENGTH, EGO_WIDTH) == (4.588, 1.9)
