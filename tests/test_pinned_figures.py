"""The reward of a fixed batch and the metrics of a fixed prediction set, pinned.

The literal values below were computed by the code before issue 13 (reward terms
as data, one answer grammar, one home for each constant) and must not move: a
refactor that changes a figure is a bug, not a new baseline.
"""

from __future__ import annotations

import numpy as np
import pytest

from r2dist.config import RewardConfig
from r2dist.data.schema import EgoState, Sample
from r2dist.evaluation import evaluate
from r2dist.rewards import score_batch
from r2dist.rewards.terms import TERMS

K = np.arange(1, 7, dtype=np.float64)


def _curve(speed: float, yaw_rate: float) -> np.ndarray:
    """A constant-speed, constant-yaw-rate future [6, 2] (0.5 s steps)."""
    t = 0.5 * K
    if yaw_rate == 0.0:
        return np.stack([speed * t, np.zeros(6)], axis=1)
    r = speed / yaw_rate
    return np.stack([r * np.sin(yaw_rate * t), r * (1 - np.cos(yaw_rate * t))], axis=1)


def _pts(traj: np.ndarray, fmt: str = "({:.2f}, {:.2f})") -> str:
    return ", ".join(fmt.format(x, y) for x, y in traj)


TARGETS = [_curve(4.0, 0.0), _curve(6.0, 0.2), _curve(3.0, -0.3), _curve(0.0, 0.0)]
V0 = [4.0, 5.5, 3.2, 0.0]


def batch_inputs() -> tuple[list[str], np.ndarray, np.ndarray]:
    """Responses covering every path of the parser and the reward, with their targets."""
    a, b, c, d = TARGETS
    texts = [
        f"<think>keep lane</think><answer>{_pts(a)}</answer>",  # strict, exact
        f"<think>turn</think>\n<answer>{_pts(b + 0.3 * np.stack([K, -K], 1))}</answer>",
        f"<answer>{_pts(c, '[{:.1f}, {:.1f}]')}</answer>",  # lenient only: no think
        "<think>I do not know</think><answer>go straight</answer>",  # invalid
        f"<think>far</think><answer>{_pts(a * 400.0)}</answer>",  # out of range: invalid
        f"<think>x</think><answer>{_pts(np.vstack([b, b[:2]]))}</answer>",  # 8 points: lenient
        f"<think>stop</think><answer>{_pts(d)}</answer>",  # standing still: heading_eps
        f"<think>wobble</think><answer>{_pts(c + np.stack([0 * K, (-1) ** K], 1))}</answer>",
    ]
    targets = np.stack([a, b, c, a, a, b, d, c])
    v0 = np.array([V0[0], V0[1], V0[2], V0[0], V0[0], V0[1], V0[3], V0[2]])
    return texts, targets, v0


CONFIGS = {
    "default": RewardConfig(),
    "exp_bicycle": RewardConfig(transform="exp", steering="bicycle"),
    "neg_weighted_no_format": RewardConfig(
        weights={"pos": 0.4, "ste": 0.3, "vel": 0.2, "tem": 0.1}, transform="neg", use_format=False
    ),
    "no_tem": RewardConfig(weights={"tem": 0.0}),
}


def _agents(step_boxes: list[list[float]]) -> tuple:
    return tuple(tuple(tuple(box) for box in step_boxes) for _ in range(6))


def eval_inputs() -> tuple[list[Sample], list]:
    """Four samples with agents near the path and a mix of response, trajectory, none."""
    history = tuple(
        EgoState(-0.5 * j, -2.0 * j, 0.0, 0.0, 4.0, (0.0, 0.0), 0.0) for j in (3, 2, 1, 0)
    )
    near = [[8.0, 1.5, 4.5, 1.9, 0.1], [14.0, -2.5, 4.0, 2.0, 0.0]]
    samples = [
        Sample(
            f"s{i}", f"images/s{i}.png", history, TARGETS[i], _agents(near if i % 2 else []), None
        )
        for i in range(4)
    ]
    texts, _, _ = batch_inputs()
    preds = [texts[0], TARGETS[1] + np.stack([0 * K, 0.4 * K], 1), None, texts[7]]
    return samples, preds


def _flat(value, prefix: str = "") -> dict[str, object]:
    if isinstance(value, dict):
        out: dict[str, object] = {}
        for k, v in value.items():
            out.update(_flat(v, f"{prefix}/{k}" if prefix else str(k)))
        return out
    if isinstance(value, list):
        out = {}
        for i, v in enumerate(value):
            out.update(_flat(v, f"{prefix}[{i}]"))
        return out
    return {prefix: value}


def _assert_same(got, want) -> None:
    """Every pinned figure unmoved; the only new fields are terms registered since (their
    names come from the registry, ``TERMS``: a term with a default weight of 0 moves nothing)."""
    got, want = _flat(got), _flat(want)
    assert set(want) <= set(got), sorted(set(want) - set(got))
    new = sorted(k for k in set(got) - set(want) if k.rsplit("/", 1)[-1] not in TERMS)
    assert not new, new
    for k, w in want.items():
        g = got[k]
        if isinstance(w, float) and not isinstance(g, bool):
            assert g == pytest.approx(w, rel=0, abs=1e-12), k
        else:
            assert g == w, k


# Computed by the code at commit 6d0ace5 (before issue 13); see the module docstring. Only
# the names moved since: a row's ``reward`` is ``total``, ``r_pos`` is ``pos`` (and so on),
# and the terms' ``use_*``/``lambda_*`` switches are ``reward.weights``.
PINNED = {
    "default": [
        {
            "valid": True,
            "total": 2.0,
            "format": 1.0,
            "r_acc": 1.0,
            "pos": 0.0,
            "ste": 0.0,
            "vel": 0.0,
            "tem": 0.0,
            "penalty": 0.0,
        },
        {
            "valid": True,
            "total": 1.2403013791473128,
            "format": 1.0,
            "r_acc": 0.24030137914731287,
            "pos": 2.7298945247284157,
            "ste": 0.013506171400294963,
            "vel": 0.2021350634385131,
            "tem": 0.21590519240902872,
            "penalty": 3.1614409519762523,
        },
        {
            "valid": True,
            "total": 0.9467213549938488,
            "format": 0.0,
            "r_acc": 0.9467213549938488,
            "pos": 0.002183440693270273,
            "ste": 0.0009244487339342191,
            "vel": 0.0067423181507499505,
            "tem": 0.04642680014465828,
            "penalty": 0.056277007722612724,
        },
        {
            "valid": False,
            "total": 0.0,
            "format": 0.0,
            "r_acc": 0.0,
            "pos": None,
            "ste": None,
            "vel": None,
            "tem": None,
            "penalty": None,
        },
        {
            "valid": False,
            "total": 0.0,
            "format": 0.0,
            "r_acc": 0.0,
            "pos": None,
            "ste": None,
            "vel": None,
            "tem": None,
            "penalty": None,
        },
        {
            "valid": True,
            "total": 0.9505789945537473,
            "format": 0.0,
            "r_acc": 0.9505789945537473,
            "pos": 1.2117045214744188e-05,
            "ste": 8.61603869928439e-07,
            "vel": 8.04003038022461e-05,
            "tem": 0.051897045545661526,
            "penalty": 0.051990424498548446,
        },
        {
            "valid": True,
            "total": 2.0,
            "format": 1.0,
            "r_acc": 1.0,
            "pos": 0.0,
            "ste": 0.0,
            "vel": 0.0,
            "tem": 0.0,
            "penalty": 0.0,
        },
        {
            "valid": True,
            "total": 1.0704198424559412,
            "format": 1.0,
            "r_acc": 0.0704198424559413,
            "pos": 0.9987751834313082,
            "ste": 1.0492895875732586,
            "vel": 3.652895024612653,
            "tem": 7.4995831923290766,
            "penalty": 13.200542987946296,
        },
    ],
    "exp_bicycle": [
        {
            "valid": True,
            "total": 2.0,
            "format": 1.0,
            "r_acc": 1.0,
            "pos": 0.0,
            "ste": 0.0,
            "vel": 0.0,
            "tem": 0.0,
            "penalty": 0.0,
        },
        {
            "valid": True,
            "total": 1.0428984192942385,
            "format": 1.0,
            "r_acc": 0.04289841929423862,
            "pos": 2.7298945247284157,
            "ste": 0.004233829239785626,
            "vel": 0.2021350634385131,
            "tem": 0.21265688260843646,
            "penalty": 3.148920300015151,
        },
        {
            "valid": True,
            "total": 0.926707160661086,
            "format": 0.0,
            "r_acc": 0.926707160661086,
            "pos": 0.002183440693270273,
            "ste": 0.007945213056822628,
            "vel": 0.0067423181507499505,
            "tem": 0.059246691464346385,
            "penalty": 0.07611766336518924,
        },
        {
            "valid": False,
            "total": 0.0,
            "format": 0.0,
            "r_acc": 0.0,
            "pos": None,
            "ste": None,
            "vel": None,
            "tem": None,
            "penalty": None,
        },
        {
            "valid": False,
            "total": 0.0,
            "format": 0.0,
            "r_acc": 0.0,
            "pos": None,
            "ste": None,
            "vel": None,
            "tem": None,
            "penalty": None,
        },
        {
            "valid": True,
            "total": 0.9565035819713782,
            "format": 0.0,
            "r_acc": 0.9565035819713782,
            "pos": 1.2117045214744188e-05,
            "ste": 2.1876014479710185e-06,
            "vel": 8.04003038022461e-05,
            "tem": 0.04437604028500677,
            "penalty": 0.04447074523547173,
        },
        {
            "valid": True,
            "total": 2.0,
            "format": 1.0,
            "r_acc": 1.0,
            "pos": 0.0,
            "ste": 0.0,
            "vel": 0.0,
            "tem": 0.0,
            "penalty": 0.0,
        },
        {
            "valid": True,
            "total": 1.0000003721962536,
            "format": 1.0,
            "r_acc": 3.721962536544427e-07,
            "pos": 0.9987751834313082,
            "ste": 1.2842705449551965,
            "vel": 3.652895024612653,
            "tem": 8.86790380519964,
            "penalty": 14.803844558198797,
        },
    ],
    "neg_weighted_no_format": [
        {
            "valid": True,
            "total": -0.0,
            "format": 1.0,
            "r_acc": -0.0,
            "pos": 0.0,
            "ste": 0.0,
            "vel": 0.0,
            "tem": 0.0,
            "penalty": 0.0,
        },
        {
            "valid": True,
            "total": -1.1580271932400603,
            "format": 1.0,
            "r_acc": -1.1580271932400603,
            "pos": 2.7298945247284157,
            "ste": 0.013506171400294963,
            "vel": 0.2021350634385131,
            "tem": 0.21590519240902872,
            "penalty": 1.1580271932400603,
        },
        {
            "valid": True,
            "total": -0.0071418545421041936,
            "format": 0.0,
            "r_acc": -0.0071418545421041936,
            "pos": 0.002183440693270273,
            "ste": 0.0009244487339342191,
            "vel": 0.0067423181507499505,
            "tem": 0.04642680014465828,
            "penalty": 0.0071418545421041936,
        },
        {
            "valid": False,
            "total": -100.0,
            "format": 0.0,
            "r_acc": -100.0,
            "pos": None,
            "ste": None,
            "vel": None,
            "tem": None,
            "penalty": None,
        },
        {
            "valid": False,
            "total": -100.0,
            "format": 0.0,
            "r_acc": -100.0,
            "pos": None,
            "ste": None,
            "vel": None,
            "tem": None,
            "penalty": None,
        },
        {
            "valid": True,
            "total": -0.005210889914573478,
            "format": 0.0,
            "r_acc": -0.005210889914573478,
            "pos": 1.2117045214744188e-05,
            "ste": 8.61603869928439e-07,
            "vel": 8.04003038022461e-05,
            "tem": 0.051897045545661526,
            "penalty": 0.005210889914573478,
        },
        {
            "valid": True,
            "total": -0.0,
            "format": 1.0,
            "r_acc": -0.0,
            "pos": 0.0,
            "ste": 0.0,
            "vel": 0.0,
            "tem": 0.0,
            "penalty": 0.0,
        },
        {
            "valid": True,
            "total": -2.194834273799939,
            "format": 1.0,
            "r_acc": -2.194834273799939,
            "pos": 0.9987751834313082,
            "ste": 1.0492895875732586,
            "vel": 3.652895024612653,
            "tem": 7.4995831923290766,
            "penalty": 2.194834273799939,
        },
    ],
    "no_tem": [
        {
            "valid": True,
            "total": 2.0,
            "format": 1.0,
            "r_acc": 1.0,
            "pos": 0.0,
            "ste": 0.0,
            "vel": 0.0,
            "tem": 0.0,
            "penalty": 0.0,
        },
        {
            "valid": True,
            "total": 1.2534510041063949,
            "format": 1.0,
            "r_acc": 0.2534510041063948,
            "pos": 2.7298945247284157,
            "ste": 0.013506171400294963,
            "vel": 0.2021350634385131,
            "tem": 0.21590519240902872,
            "penalty": 2.945535759567224,
        },
        {
            "valid": True,
            "total": 0.990245872601661,
            "format": 0.0,
            "r_acc": 0.990245872601661,
            "pos": 0.002183440693270273,
            "ste": 0.0009244487339342191,
            "vel": 0.0067423181507499505,
            "tem": 0.04642680014465828,
            "penalty": 0.009850207577954443,
        },
        {
            "valid": False,
            "total": 0.0,
            "format": 0.0,
            "r_acc": 0.0,
            "pos": None,
            "ste": None,
            "vel": None,
            "tem": None,
            "penalty": None,
        },
        {
            "valid": False,
            "total": 0.0,
            "format": 0.0,
            "r_acc": 0.0,
            "pos": None,
            "ste": None,
            "vel": None,
            "tem": None,
            "penalty": None,
        },
        {
            "valid": True,
            "total": 0.9999066297659277,
            "format": 0.0,
            "r_acc": 0.9999066297659277,
            "pos": 1.2117045214744188e-05,
            "ste": 8.61603869928439e-07,
            "vel": 8.04003038022461e-05,
            "tem": 0.051897045545661526,
            "penalty": 9.337895288691873e-05,
        },
        {
            "valid": True,
            "total": 2.0,
            "format": 1.0,
            "r_acc": 1.0,
            "pos": 0.0,
            "ste": 0.0,
            "vel": 0.0,
            "tem": 0.0,
            "penalty": 0.0,
        },
        {
            "valid": True,
            "total": 1.1492323533494488,
            "format": 1.0,
            "r_acc": 0.14923235334944893,
            "pos": 0.9987751834313082,
            "ste": 1.0492895875732586,
            "vel": 3.652895024612653,
            "tem": 7.4995831923290766,
            "penalty": 5.700959795617219,
        },
    ],
    "eval_metrics": {
        "stp3": {
            "l2_1s": 1.011445677719385,
            "l2_2s": 1.6129983520633435,
            "l2_3s": 2.211908455020956,
            "l2_avg": 1.6121174949345616,
            "collision_1s": 16.666666666666664,
            "collision_2s": 33.33333333333333,
            "collision_3s": 22.222222222222218,
            "collision_avg": 24.074074074074073,
        },
        "uniad": {
            "l2_1s": 1.2702214595017276,
            "l2_2s": 2.4331871288777287,
            "l2_3s": 3.569622918577746,
            "l2_avg": 2.424343835652401,
            "collision_1s": 33.33333333333333,
            "collision_2s": 66.66666666666666,
            "collision_3s": 0.0,
            "collision_avg": 33.33333333333333,
        },
        "autodrive_r2": {
            "l2_1s": 0.8820577868282136,
            "l2_2s": 1.0950301558217939,
            "l2_3s": 1.2475667866334021,
            "l2_avg": 1.0748849097611366,
        },
        "valid_rate": 0.75,
        "num_samples": 4,
        "num_valid": 3,
        "reward": {
            "total": 1.0623630508965551,
            "format": 0.75,
            "r_acc": 0.3123630508965551,
            "pos": 11.754216666666666,
            "ste": 0.27201583299550697,
            "vel": 7.106469177803413,
            "tem": 2.7380401665091996,
            "penalty": 21.870741843974788,
        },
        "feasibility": {
            "lateral_accel": 0.3333333333333333,
            "turning_radius": 0.3333333333333333,
            "jerk": 0.6666666666666666,
        },
        "options": {
            "exclude_gt_collisions": False,
            "gt_collision_steps": 3,
            "drop_invalid_like_released": False,
            "num_dropped": 0,
            "ego_length": 4.084,
            "ego_width": 1.85,
        },
    },
    "eval_rows": [
        {
            "id": "s0",
            "valid": True,
            "format": 1.0,
            "pos": 0.0,
            "ste": 0.0,
            "vel": 0.0,
            "tem": 0.0,
            "penalty": 0.0,
            "r_acc": 1.0,
            "total": 2.0,
            "l2": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            "collision": [False, False, False, False, False, False],
        },
        {
            "id": "s1",
            "valid": True,
            "format": 1.0,
            "pos": 2.426666666666667,
            "ste": 0.01459291303606356,
            "vel": 0.09294086674356779,
            "tem": 0.7454758073644573,
            "penalty": 3.279676253810756,
            "r_acc": 0.23366253442875945,
            "total": 1.2336625344287595,
            "l2": [0.4, 0.8, 1.2000000000000002, 1.6, 2.0, 2.4000000000000004],
            "collision": [False, True, True, True, False, False],
        },
        {
            "id": "s2",
            "valid": False,
            "format": 0.0,
            "pos": None,
            "ste": None,
            "vel": None,
            "tem": None,
            "penalty": None,
            "r_acc": 0.0,
            "total": 0.0,
            "l2": None,
            "collision": None,
        },
        {
            "id": "s3",
            "valid": True,
            "format": 1.0,
            "pos": 32.83598333333333,
            "ste": 0.8014545859504573,
            "vel": 21.22646666666667,
            "tem": 7.468644692163142,
            "penalty": 62.3325492781136,
            "r_acc": 0.015789669157460853,
            "total": 1.0157896691574608,
            "l2": [
                1.8580096878111265,
                3.010664378505183,
                4.787744771810628,
                5.699561386633186,
                7.749503209883844,
                8.308868755733238,
            ],
            "collision": [False, False, False, True, False, False],
        },
    ],
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_reward_of_the_fixed_batch_is_pinned(name: str) -> None:
    texts, targets, v0 = batch_inputs()
    _assert_same(score_batch(texts, targets, v0, CONFIGS[name]).rows(), PINNED[name])


def test_metrics_of_the_fixed_predictions_are_pinned() -> None:
    samples, preds = eval_inputs()
    result = evaluate(samples, preds, CONFIGS["default"])
    _assert_same(result.metrics, PINNED["eval_metrics"])
    _assert_same(result.per_sample, PINNED["eval_rows"])
