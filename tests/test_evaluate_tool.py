"""evaluate() and tools/evaluate.py on a tiny hand-checked dataset."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from r2dist.config import RewardConfig
from r2dist.data.io import load_dataset
from r2dist.data.prompts import format_response
from r2dist.evaluation import evaluate, format_table, write_report
from r2dist.rewards.terms import PENALTY, TERMS

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "evaluate.py"
K = np.arange(1, 7)
GT = np.stack([2.0 * K, np.zeros(6)], axis=1)  # 4 m/s straight, the current speed
OFFSET = np.stack([np.zeros(6), 0.5 * K], axis=1)  # s1's prediction: 0.5 k m to the left


def _load_main():
    """tools/ is not a package: load the CLI module from its file."""
    spec = importlib.util.spec_from_file_location("evaluate_tool", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


main = _load_main()


def _row(sid: str, agents: list[list[list[float]]]) -> dict:
    history = [
        {"t": -0.5 * j, "x": -2.0 * j, "y": 0.0, "heading": 0.0, "speed": 4.0,
         "accel": [0.0, 0.0], "steering": 0.0}
        for j in (3, 2, 1, 0)
    ]  # fmt: skip
    return {
        "id": sid,
        "image": f"images/{sid}.png",
        "history": history,
        "future": GT.tolist(),
        "agents": agents,
        "cot": None,
        "meta": {"source": "test", "scenario": "cruise"},
    }


def write_dataset(root: Path) -> Path:
    """s0: an agent on the path at step 6 (the GT hits it too); s1, s2: agents far away."""
    far = [[[50.0, 20.0, 4.0, 2.0, 0.0]] for _ in range(6)]
    rows = [_row("s0", [[] for _ in range(5)] + [[[12.0, 0.0, 4.0, 2.0, 0.0]]])]
    rows += [_row("s1", far), _row("s2", far)]
    (root / "images").mkdir(parents=True)
    for r in rows:
        Image.new("RGB", (8, 8)).save(root / r["image"])
    (root / "samples.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return root


def write_predictions(path: Path, lines: list[str] | None = None) -> Path:
    if lines is None:
        lines = [
            json.dumps({"id": "s0", "response": format_response("keep lane", GT, 2)}),
            json.dumps({"id": "s1", "trajectory": (GT + OFFSET).tolist()}),
        ]  # s2 has no prediction: an invalid answer, with a warning
    path.write_text("".join(line + "\n" for line in lines))
    return path


def run_tool(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(TOOL), *args], capture_output=True, text=True, cwd=ROOT, timeout=120
    )


@pytest.fixture(scope="module")
def tool_run(tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    """One run of the tool as a user would: s0 answered, s1 a trajectory, s2 missing."""
    tmp = tmp_path_factory.mktemp("tool")
    data = write_dataset(tmp / "data")
    preds = write_predictions(tmp / "preds.jsonl")
    out = tmp / "out"
    return run_tool("--dataset", str(data), "--predictions", str(preds), "--out", str(out)), out


def test_tool_writes_the_hand_computed_metrics(tool_run) -> None:
    proc, out = tool_run
    assert proc.returncode == 0, proc.stderr
    assert "warning: 1 of 3 samples have no prediction" in proc.stderr and "s2" in proc.stderr
    assert "stp3" in proc.stdout and "valid 0.667 (2/3)" in proc.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert (m["num_samples"], m["num_valid"], m["valid_rate"]) == (3, 2, pytest.approx(2 / 3))
    # Per-step mean L2 over the 2 valid answers: D_k = (0 + 0.5 k) / 2 = 0.25 k.
    # stp3: mean(D_1..D_t): 0.375, 0.625, 0.875, avg 0.625
    assert m["stp3"]["l2_1s"] == pytest.approx(0.375)
    assert m["stp3"]["l2_2s"] == pytest.approx(0.625)
    assert m["stp3"]["l2_3s"] == pytest.approx(0.875)
    assert m["stp3"]["l2_avg"] == pytest.approx(0.625)
    # uniad: D_2, D_4, D_6 = 0.5, 1.0, 1.5, avg 1.0
    assert [m["uniad"][f"l2_{h}"] for h in ("1s", "2s", "3s", "avg")] == pytest.approx(
        [0.5, 1.0, 1.5, 1.0]
    )
    # autodrive_r2 is linear: 0.25 x (1.25, 77/48, 11.15/6) from d_k = k (test_metrics)
    r2 = [0.25 * 1.25, 0.25 * 77 / 48, 0.25 * 11.15 / 6]
    assert [m["autodrive_r2"][f"l2_{h}"] for h in ("1s", "2s", "3s")] == pytest.approx(r2)
    assert set(m["autodrive_r2"]) == {"l2_1s", "l2_2s", "l2_3s", "l2_avg"}
    # Collision: s0's ego box at (12, 0) overlaps the agent at step 6, s1's at (12, 3) does
    # not: per-step rates 0, 0, 0, 0, 0, 50 %.
    # stp3 3s = 50 / 6 = 8.33, avg = 8.33 / 3; uniad 3s = 50, avg 50 / 3
    assert m["stp3"]["collision_2s"] == 0.0
    assert m["stp3"]["collision_3s"] == pytest.approx(50 / 6)
    assert m["stp3"]["collision_avg"] == pytest.approx(50 / 18)
    assert m["uniad"]["collision_3s"] == pytest.approx(50.0)
    assert m["uniad"]["collision_avg"] == pytest.approx(50 / 3)
    assert m["options"]["gt_collision_steps"] == 1
    # Rewards. s0 is perfect and smooth (v_k = 4 = v_0): r_acc 1, format 1, reward 2.
    # s1, segments (2, 0.5): r_pos = 0.25 * (1+4+9+16+25+36) / 6 = 3.7916667;
    # heading atan(0.25) against 0: r_ste = atan(0.25)^2 = 0.0600145;
    # v = 2 sqrt(4.25) = 4.1231: r_vel = (v - 4)^2 = 0.0151550;
    # r_tem = atan(0.25)^2 / 6 + (v - 4)^2 / 6 = 0.0125283 (only the first step changes);
    # P = 3.8793645, r_acc = 1 / (1 + P) = 0.2049447, format 1 (a trajectory).
    # s2 (missing): 0, 0, 0.
    th, v = math.atan(0.25), 2 * math.sqrt(4.25)
    p = 0.25 * 91 / 6 + th**2 + (v - 4) ** 2 + th**2 / 6 + (v - 4) ** 2 / 6
    rw = m["reward"]
    assert rw["total"] == pytest.approx((2 + 1 + 1 / (1 + p)) / 3)
    assert rw["format"] == pytest.approx(2 / 3)
    assert rw["r_acc"] == pytest.approx((1 + 1 / (1 + p)) / 3)
    assert rw["pos"] == pytest.approx(0.25 * 91 / 6 / 2)  # over the valid answers
    assert rw["penalty"] == pytest.approx(p / 2)
    # Feasibility: s1 leaves heading 0 at atan(0.25) over a first chord of 2.06 m:
    # kappa_1 = 0.245 / (2.06 / 2) = 0.238 1/m, radius 4.2 m < 4.58 m; its lateral
    # acceleration 4.06^2 * 0.238 = 3.9 < 7.85 and jerk 1.3 < 2.5 pass.
    assert m["feasibility"] == {"lateral_accel": 0.0, "turning_radius": 0.5, "jerk": 0.0}


def test_tool_writes_per_sample_rows_and_plots(tool_run) -> None:
    proc, out = tool_run
    assert proc.returncode == 0, proc.stderr
    rows = [json.loads(line) for line in (out / "per_sample.jsonl").read_text().splitlines()]
    assert [r["id"] for r in rows] == ["s0", "s1", "s2"]
    assert rows[0]["collision"] == [False] * 5 + [True] and rows[0]["total"] == 2.0
    assert rows[1]["l2"] == pytest.approx((0.5 * K).tolist())
    assert rows[2] == {
        "id": "s2", "valid": False, "format": 0.0, **dict.fromkeys((*TERMS, PENALTY)),
        "r_acc": 0.0, "total": 0.0, "l2": None, "collision": None,
    }  # fmt: skip
    for name in ("l2_horizon.png", "bev_worst_01.png", "bev_worst_02.png"):
        assert (out / name).stat().st_size > 1000


def test_corrupt_predictions_line_names_file_and_line(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "data")
    good = json.dumps({"id": "s0", "trajectory": GT.tolist()})
    preds = write_predictions(tmp_path / "p.jsonl", [good, '{"id": "s1", "response": '])
    proc = run_tool("--dataset", str(data), "--predictions", str(preds), "--out", str(tmp_path))
    assert proc.returncode == 2
    assert f"{preds}:2" in proc.stderr and "invalid JSON" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ({"id": "s9", "response": "x"}, "p.jsonl:1: field 'id': id 's9' is not in the dataset"),
        ({"id": "s0"}, "p.jsonl:1: expected exactly one of"),
        ({"id": "s0", "trajectory": [[1, 2]] * 5}, "p.jsonl:1: field 'trajectory'"),
        ({"id": "s0", "response": 3}, "p.jsonl:1: field 'response': expected a string"),
    ],
)
def test_bad_predictions_rows(tmp_path: Path, capsys, line: dict, message: str) -> None:
    data = write_dataset(tmp_path / "data")
    preds = write_predictions(tmp_path / "p.jsonl", [json.dumps(line)])
    assert main(["--dataset", str(data), "--predictions", str(preds), "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err


def test_duplicate_prediction_and_bad_dataset(tmp_path: Path, capsys) -> None:
    data = write_dataset(tmp_path / "data")
    row = json.dumps({"id": "s0", "response": "x"})
    preds = write_predictions(tmp_path / "p.jsonl", [row, row])
    assert main(["--dataset", str(data), "--predictions", str(preds), "--out", str(tmp_path)]) == 2
    assert "p.jsonl:2: field 'id': duplicate id 's0' (first on line 1)" in capsys.readouterr().err
    args = ["--dataset", str(tmp_path / "nope"), "--predictions", str(preds), "--out", "x"]
    assert main(args) == 2
    assert "not a dataset directory" in capsys.readouterr().err


# --------------------------------------------------------------------------- evaluate()


@pytest.fixture(scope="module")
def samples(tmp_path_factory) -> list:
    return load_dataset(write_dataset(tmp_path_factory.mktemp("d") / "data")).samples


def test_no_valid_answer_gives_nulls_not_nan(samples, tmp_path: Path) -> None:
    result = evaluate(samples, ["junk", None, np.full((6, 2), np.nan)], RewardConfig())
    m = result.metrics
    assert m["num_valid"] == 0 and m["valid_rate"] == 0.0
    assert set(m["stp3"].values()) == {None} and set(m["autodrive_r2"].values()) == {None}
    assert set(m["feasibility"].values()) == {None}
    assert all(m["reward"][name] is None for name in (*TERMS, PENALTY))
    assert m["reward"]["total"] == 0.0
    write_report(result, samples, tmp_path)  # allow_nan=False: raises on any NaN
    assert "-" in format_table(m)


def test_released_script_mode_and_gt_exclusion(samples) -> None:
    preds = [GT, "junk", GT + OFFSET]
    default = evaluate(samples, preds, RewardConfig()).metrics
    released = evaluate(samples, preds, RewardConfig(), drop_invalid_like_released=True).metrics
    assert (default["num_samples"], default["valid_rate"]) == (3, pytest.approx(2 / 3))
    assert (released["num_samples"], released["valid_rate"]) == (2, 1.0)
    assert released["options"]["num_dropped"] == 1
    assert released["stp3"] == default["stp3"]  # L2 is over valid answers either way
    assert released["reward"]["total"] == pytest.approx(default["reward"]["total"] * 3 / 2)
    excluded = evaluate(samples, preds, RewardConfig(), exclude_gt_collisions=True).metrics
    assert default["uniad"]["collision_3s"] == 50.0 and excluded["uniad"]["collision_3s"] == 0.0
    only = evaluate(samples, preds, RewardConfig(), protocols=["uniad"]).metrics
    assert "stp3" not in only and "uniad" in only
    with pytest.raises(ValueError, match="unknown protocol"):
        evaluate(samples, preds, RewardConfig(), protocols=["vad"])
    with pytest.raises(ValueError, match="2 predictions for 3 samples"):
        evaluate(samples, preds[:2], RewardConfig())


@settings(max_examples=25, deadline=None)
@given(st.permutations(range(3)), st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_metrics_do_not_depend_on_sample_order(samples, order, shifts) -> None:
    preds = [GT + s for s in shifts]
    preds[1] = format_response("t", preds[1], 2)
    base = evaluate(samples, preds, RewardConfig()).metrics
    perm = evaluate([samples[i] for i in order], [preds[i] for i in order], RewardConfig()).metrics
    for key in ("stp3", "uniad", "autodrive_r2", "reward", "feasibility"):
        assert perm[key] == pytest.approx(base[key], rel=1e-12, abs=1e-12)
