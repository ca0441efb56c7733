"""Reward throughput: parse-and-score responses/s, vectorised vs the per-sample oracle.

    python tools/bench_reward.py [--sizes 64 256 ...] [--repeats 3] [--seed 0]

Responses look like a trained policy's: a four-step reasoning block of about
1.7k characters and a 6-waypoint answer, with about 12% invalid or
off-format answers (truncated, 5 waypoints, no tags, absurd values, text
outside the frame). Both implementations score the same batches in the
same run on one thread pinned to one core; the table is followed by one
JSON line (the last line of output), also written to
``docs/results/bench_reward.json`` (``--result``; ``r2dist.results``: the command,
commit, date and machine beside it).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy loads its BLAS

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from r2dist import results as result_files  # noqa: E402
from r2dist.config import RewardConfig  # noqa: E402
from r2dist.data.prompts import format_response, format_waypoints  # noqa: E402
from r2dist.rewards import score_batch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from reward_oracle import score_one  # noqa: E402  (the tests' plain-Python oracle)

SIZES = (64, 256, 1024, 4096, 16384, 65536)
POOL = 8192  # distinct responses, cycled to fill larger batches

_THINK = """
### 1. Visual Analysis
Image analysis results:
- Vehicle's intended direction: {direction} (steering wheel angle: {steer:.2f} rad)
- Obstacles ahead: car detected ahead at about {gap:.1f} m, moving straight; no pedestrian.
- Traffic signal: {light} detected.
### 2. Motion Modeling
Using historical data in Past Vehicle Status with 6 time points:
{history}
Calculations:
- Average acceleration: a_avg_x = {ax:.2f} m/s^2, a_avg_y = {ay:.2f} m/s^2
- Velocity prediction: v_x = {v:.2f} + {ax:.2f} x 0.5 = {v1:.2f} m/s
- Position prediction: x(t+1) = 0.00 + {v1:.2f} x 0.5 + 0.5 x {ax:.2f} x 0.25 = {x1:.2f} m
- Lateral offset: dy = v x tan(theta) = {v:.2f} x tan({steer:.2f}) = {dy:.2f} m
### 3. Logical Deductions
Safety check: run a red light? no. Collide with car ahead? no. Hit pedestrian? no.
Conclusion: keep lane and {action}.
### 4. Self-Reflection Validation
Validation: the predicted position (x={x6:.2f}, y={y6:.2f}) requires an average speed of
{vreq:.2f} m/s; is this achievable with the acceleration history? yes. Wait, let me re-check
the lateral offset: {dy:.2f} m over 3 s is consistent with the steering angle. Adjustment: none.
"""


def _history(rng: np.random.Generator, v: float) -> str:
    rows = []
    for i, t in enumerate(np.arange(-2.5, 0.01, 0.5)):
        rows.append(
            f"t{i + 1} ({t:+.1f}s): [x={v * t:.2f}, y={rng.normal(0, 0.05):.2f}], v={v:.2f}m/s, "
            f"a=({rng.normal(0, 0.3):.2f}, {rng.normal(0, 0.1):.2f})m/s^2, steering={rng.normal(0, 0.02):.3f}"
        )
    return "\n".join(rows)


def _trajectory(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    v0 = rng.uniform(0.0, 15.0)
    acc, yaw_rate = rng.normal(0, 0.8), rng.normal(0, 0.08)
    t = np.arange(1, 7) * 0.5
    v = np.clip(v0 + acc * t, 0.0, None)
    yaw = yaw_rate * t
    traj = np.cumsum(np.stack([v * np.cos(yaw), v * np.sin(yaw)], axis=1) * 0.5, axis=0)
    return traj, float(v0)


def _response(rng: np.random.Generator, target: np.ndarray, v0: float) -> str:
    pred = target + rng.normal(0, 0.3, size=target.shape) * np.linspace(0.3, 1.5, 6)[:, None]
    think = _THINK.format(
        direction=rng.choice(["Straight", "Left turn", "Right turn"]),
        steer=rng.normal(0, 0.05),
        gap=rng.uniform(5, 40),
        light=rng.choice(["green", "red", "yellow", "no signal"]),
        history=_history(rng, v0),
        ax=rng.normal(0, 0.5),
        ay=rng.normal(0, 0.1),
        v=v0,
        v1=v0 + 0.2,
        x1=pred[0, 0],
        dy=pred[-1, 1],
        action=rng.choice(["maintain speed", "slow down gently", "accelerate slightly"]),
        x6=pred[-1, 0],
        y6=pred[-1, 1],
        vreq=pred[-1, 0] / 3.0,
    )
    text = format_response(think, pred, 2)
    kind = rng.random()
    if kind < 0.03:  # truncated by max_new_tokens
        return text[: int(len(text) * rng.uniform(0.5, 0.99))]
    if kind < 0.05:  # five waypoints
        return f"<think>{think}</think><answer>{format_waypoints(pred[:5], 2)}</answer>"
    if kind < 0.07:  # no tags at all
        return think + format_waypoints(pred, 2)
    if kind < 0.08:  # absurd values
        return f"<think>{think}</think><answer>{format_waypoints(pred * 1e4, 2)}</answer>"
    if kind < 0.12:  # lenient only: text after the answer
        return text + "\nI hope this helps."
    return text


def make_batch(n: int, seed: int) -> tuple[list[str], np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pool = [_trajectory(rng) for _ in range(min(n, POOL))]
    texts = [_response(rng, t, v) for t, v in pool]
    idx = np.arange(n) % len(pool)
    targets = np.stack([pool[i][0] for i in idx])
    v0 = np.array([pool[i][1] for i in idx])
    return [texts[i] for i in idx], targets, v0


def _rate(fn: Callable[[], object], n: int, repeats: int, min_time: float = 0.2) -> float:
    """Best responses/s over ``repeats`` timings, each looping until ``min_time``."""
    best = 0.0
    for _ in range(repeats):
        loops, start = 0, time.perf_counter()
        while True:
            fn()
            loops += 1
            elapsed = time.perf_counter() - start
            if elapsed >= min_time:
                break
        best = max(best, loops * n / elapsed)
    return best


def oracle_rewards(texts: list[str], targets: np.ndarray, v0: np.ndarray, cfg) -> np.ndarray:
    """The per-sample baseline: one plain-Python ``score_one`` call per response."""
    rows = [score_one(t, g, v, cfg) for t, g, v in zip(texts, targets, v0, strict=True)]
    return np.array([r["total"] for r in rows])


def measure(n: int, seed: int, repeats: int, cfg: RewardConfig) -> dict[str, float]:
    texts, targets, v0 = make_batch(n, seed)
    fast = score_batch(texts, targets, v0, cfg)
    diff = float(np.max(np.abs(fast.reward - oracle_rewards(texts, targets, v0, cfg))))
    vec = _rate(partial(score_batch, texts, targets, v0, cfg), n, repeats)
    oracle = _rate(partial(oracle_rewards, texts, targets, v0, cfg), n, repeats)
    return {
        "batch": n,
        "vectorised": round(vec),
        "oracle": round(oracle),
        "speedup": round(vec / oracle, 2),
        "max_abs_diff": diff,
        "invalid_fraction": round(1.0 - float(fast.valid.mean()), 4),
        "format_fraction": round(float(fast.format.mean()), 4),
        "mean_chars": round(float(np.mean([len(t) for t in texts]))),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--result", type=Path, default=result_files.default_path("bench_reward"),
                   help="the result file to write (r2dist.results)")
    args = p.parse_args(argv)
    if args.repeats < 1 or min(args.sizes) < 1:
        print("error: --repeats and --sizes must be >= 1", file=sys.stderr)
        return 2
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    cfg = RewardConfig()
    results = []
    print(f"{'batch':>7} {'vectorised/s':>14} {'oracle/s':>13} {'speedup':>8} {'max|diff|':>10}")
    for n in args.sizes:
        r = measure(n, args.seed, args.repeats, cfg)
        results.append(r)
        print(
            f"{n:>7} {r['vectorised']:>14,} {r['oracle']:>13,} {r['speedup']:>7.1f}x"
            f" {r['max_abs_diff']:>10.1e}"
        )
    last = results[-1]
    print(
        f"responses: {last['mean_chars']} characters on average, "
        f"{last['invalid_fraction']:.1%} invalid, {last['format_fraction']:.1%} strict format"
    )
    summary = {
        "bench": "reward",
        "unit": "responses/s",
        "threads": 1,
        "results": results,
    }
    print(json.dumps(summary))
    result_files.write(args.result, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
