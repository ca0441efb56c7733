"""The sweep report's statistics on small numbers worked by hand, and a report written
from fabricated run directories (three seeds, a shared stage, a continued variant)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from r2dist.sweep import stats
from r2dist.sweep.report import (
    ReportError,
    arm_curve,
    build_report,
    convergence,
    load_rows,
    markdown,
    paired,
    plot_curves,
    scene_figures,
    stp3_weights,
    write_report,
)
from r2dist.sweep.spec import load_sweep

# Student t quantiles from a printed table (two-sided 95 %: 0.975; two-sided 90 %: 0.95).
T975 = {2: 4.303, 3: 3.182}
T95 = {2: 2.920}


def test_a_scenes_stp3_average_weights_the_early_waypoints_most():
    """stp3 at t is the mean of the errors up to t, so the average of 1, 2, 3 s weighs
    d1, d2 by (1/2 + 1/4 + 1/6) / 3 = 0.3056, d3, d4 by (1/4 + 1/6) / 3 = 0.1389 and d5,
    d6 by (1/6) / 3 = 0.0556. Errors 1..6: 1 s = 1.5, 2 s = 2.5, 3 s = 3.5, avg = 2.5,
    where the unweighted mean of the six (3.5) is the 3 s value. Collision flags only at
    the last waypoint: 1 s 0 %, 2 s 0 %, 3 s 100/6 %, avg 100/18 = 5.556 %."""
    assert stp3_weights() == pytest.approx([0.3056, 0.3056, 0.1389, 0.1389, 0.0556, 0.0556], abs=1e-4)
    row = {"l2": [1, 2, 3, 4, 5, 6], "collision": [False] * 5 + [True]}
    assert scene_figures(row) == pytest.approx(
        {"l2_1s": 1.5, "l2_2s": 2.5, "l2_3s": 3.5, "l2_avg": 2.5, "collision_avg": 100 / 18}
    )


def test_paired_differences_are_of_the_stp3_average_over_scenes_both_answer():
    """Scene a: variant errors 1..6 against 0s: Δ avg 2.5, Δ 3 s 3.5. Scene b: the
    baseline's answer is invalid, so b counts for the reward only (2 - 1 = 1)."""
    zero = {"valid": True, "total": 1.0, "l2": [0.0] * 6, "collision": [False] * 6}
    ours = {"a": {**zero, "l2": [1, 2, 3, 4, 5, 6]}, "b": {**zero, "total": 2.0}}
    base = {"a": zero, "b": {**zero, "valid": False, "l2": None, "collision": None}}
    d = paired(ours, base)
    assert d["reward"] == [0.0, 1.0]
    assert d["l2_avg"] == pytest.approx([2.5]) and d["l2_3s"] == pytest.approx([3.5])
    with pytest.raises(ReportError, match="trials/x: evaluated on other scenes"):
        paired({"a": zero}, base, "trials/x")


def test_within_one_seed_the_standard_error_is_over_the_paired_scenes():
    """Differences 0.1, 0.3, 0.2, 0.4: mean 0.25; deviations -0.15, 0.05, -0.05, 0.15,
    squares sum 0.05, sd = sqrt(0.05 / 3) = 0.1291, s.e. = 0.1291 / 2 = 0.06455; the 95 %
    interval is 0.25 ± 3.182 x 0.06455 = 0.25 ± 0.2054 (t, 3 dof); t = 3.873 lies between
    the table's 3.182 (p = 0.05) and 5.841 (p = 0.01)."""
    s = stats.within_seed([0.1, 0.3, 0.2, 0.4])
    assert (s["mean"], s["n"], s["df"]) == (pytest.approx(0.25), 4, 3)
    assert s["se"] == pytest.approx(math.sqrt(0.05 / 3) / 2)
    assert s["ci"] == pytest.approx([0.25 - T975[3] * s["se"], 0.25 + T975[3] * s["se"]], abs=1e-3)
    assert 0.01 < s["p"] < 0.05
    assert stats.within_seed([0.5]) == {"mean": 0.5, "se": None, "n": 1, "df": 0, "ci": None, "p": None}
    assert stats.within_seed([0.0, 0.0])["p"] == 1.0  # a run paired with itself
    assert stats.within_seed([]) == {"mean": None, "se": None, "n": 0, "df": 0, "ci": None, "p": None}


def test_over_seeds_the_unit_is_the_seed_not_the_pooled_scenes():
    """Seed means 0.2, 0.3, 0.4: mean 0.3, sd 0.1, s.e. 0.1 / sqrt 3 = 0.05774, 2 dof,
    interval 0.3 ± 4.303 x 0.05774 = 0.3 ± 0.2484; t = 5.196 beyond 4.303, so p < 0.05.
    Each seed's own s.e. (0.05, 0.1, 0.4): seed 2 is within two of its own (0.4 < 0.8), so
    the difference is not robust although the t test finds it."""
    seeds = [{"mean": 0.2, "se": 0.05, "n": 2}, {"mean": 0.3, "se": 0.1, "n": 2}, {"mean": 0.4, "se": 0.4, "n": 2}]
    s = stats.across_seeds(seeds)
    assert (s["mean"], s["basis"], s["df"], s["n"]) == (pytest.approx(0.3), "seeds", 2, 3)
    assert s["se"] == pytest.approx(0.1 / math.sqrt(3))
    assert s["ci"] == pytest.approx([0.3 - 0.2484, 0.3 + 0.2484], abs=2e-4)
    assert s["p"] < 0.05 and s["robust"] is False
    seeds[2] = {"mean": 0.4, "se": 0.1, "n": 2}  # now beyond: 0.4 > 0.2
    assert stats.across_seeds(seeds)["robust"] is True
    seeds[0] = {"mean": -0.2, "se": 0.05, "n": 2}  # beyond, but of the other sign
    assert stats.across_seeds(seeds)["robust"] is False
    one = stats.across_seeds([{"mean": 0.2, "se": 0.05, "n": 9}])
    assert (one["basis"], one["robust"], one["se"]) == ("scenes", None, 0.05)


def test_a_t_interval_of_two_dof_is_wider_than_two_standard_errors():
    """Seed means 0.1, 0.2, 0.3 (s.e. 0.05774): t = 3.464, between the table's 2.920
    (p = 0.10) and 4.303 (p = 0.05); at two s.e. the old rule called it significant."""
    s = stats.across_seeds([{"mean": m, "se": 0.01, "n": 2} for m in (0.1, 0.2, 0.3)])
    assert abs(s["mean"]) > 2 * s["se"]
    assert 0.05 < s["p"] < 0.10
    assert T95[2] < s["mean"] / s["se"] < T975[2]


def test_holm_multiplies_the_ith_smallest_p_by_the_comparisons_left():
    """p = 0.01, 0.03, 0.04 (m = 3): 0.01 x 3 = 0.03; 0.03 x 2 = 0.06; 0.04 x 1 = 0.04,
    raised to the running maximum 0.06. Uncorrected all three are below 0.05; after Holm
    only the first. A product above 1 is capped at 1."""
    assert stats.holm({"a": 0.01, "b": 0.04, "c": 0.03}) == pytest.approx({"a": 0.03, "c": 0.06, "b": 0.06})
    assert stats.holm({"a": 0.6, "b": 0.7}) == {"a": 1.0, "b": 1.0}
    assert stats.holm({}) == {}


def test_a_trend_is_the_least_squares_slope_per_step():
    """Losses 1, 3, 2, 4 at steps 1..4: mean 2.5; step deviations -1.5, -0.5, 0.5, 1.5,
    loss deviations -1.5, 0.5, -0.5, 1.5; slope = (2.25 - 0.25 - 0.25 + 2.25) / 5 = 0.8."""
    assert stats.trend([1, 2, 3, 4], [1, 3, 2, 4]) == {"mean": 2.5, "slope_per_step": pytest.approx(0.8), "n": 4}
    assert stats.trend([7], [1.0]) == {"mean": 1.0, "slope_per_step": None, "n": 1}


# --- fabricated run directories -------------------------------------------------------

SCENES = ("a", "b")


def write_run(run_dir: Path, stage: str, l2: dict[str, float], collide: tuple[bool, ...] = (False,) * 6,
              steps: int = 150, step_s: float = 0.5, evals: dict[int, float] | None = None) -> None:
    """A finished run: every scene's six errors equal ``l2[scene]`` (so its stp3 avg is that
    value), loss 2 - 0.01 step, ``evals`` (step: held-out L2) logged as the trainer does."""
    (run_dir / "eval" / stage).mkdir(parents=True)
    rows = [
        {"id": s, "valid": True, "format": 1.0, "total": 0.0, "pos": 0.0, "ste": 0.0, "vel": 0.0,
         "tem": 0.0, "l2": [l2[s]] * 6, "collision": list(collide)}
        for s in SCENES
    ]  # fmt: skip
    (run_dir / "eval" / stage / "per_sample.jsonl").write_text("\n".join(map(json.dumps, rows)))
    mean = sum(l2.values()) / len(l2)
    figures = {"l2_1s": mean, "l2_2s": mean, "l2_3s": mean, "l2_avg": mean, "collision_avg": 0.0}
    summary = {stage: {"stp3": figures, "reward": {"total": 2.0}, "valid_rate": 1.0}}
    (run_dir / "summary.json").write_text(json.dumps({"stages": summary}))
    loss = "sft/loss" if stage == "sft" else "actor/pg_loss"
    lines = [{"step": s, loss: 2 - 0.01 * s, "timing_s/step": step_s} for s in range(1, steps + 1)]
    if stage == "grpo":  # half its groups without reward spread after step 50, a quarter before
        for line in lines:
            line.update({"reward/frac_zero_std": 0.5 if line["step"] > 50 else 0.25, "actor/entropy": 0.004})
    lines.insert(9, {"step": 10, loss: 99.0, "timing_s/step": 50.0})  # lost to a kill, re-run
    for step, value in (evals or {steps: mean}).items():
        lines.append({"step": step, "eval/valid_rate": 1.0, "eval/stp3/l2_avg": value})
    (run_dir / "metrics.jsonl").write_text("\n".join(map(json.dumps, lines)))


SWEEP = """name: fab
recipe: smoke
overrides: [eval.base=false]
seeds: [0, 1, 2]
baseline: grpo
shared:
  sft: {overrides: ["stages=[sft]", sft.steps=150]}
variants:
  sft_only: {shared: sft, group: stages, paper_l2: 0.3}
  grpo: {from: sft, group: stages, paper_l2: 0.2}
  more: {continue: sft, overrides: [sft.steps=300, sft.schedule_steps=150], group: stages}
"""

# Per seed, the variant's per-scene stp3 avg minus the baseline's (baseline 0 everywhere).
MORE = {0: (0.15, 0.25), 1: (0.2, 0.4), 2: (0.0, 0.8)}  # means 0.2, 0.3, 0.4; s.e. 0.05, 0.1, 0.4


@pytest.fixture
def fabricated(tmp_path: Path):
    (tmp_path / "fab.yaml").write_text(SWEEP)
    sweep = load_sweep(tmp_path / "fab.yaml", tmp_path / "out")
    for seed in sweep.seeds:
        write_run(Path(sweep.shared_run("sft", seed).output_dir), "sft", {"a": 0.5, "b": 0.5})
        write_run(Path(sweep.run_of("grpo", seed).output_dir), "grpo", {"a": 0.0, "b": 0.0},
                  evals={50: 0.3, 150: 0.0})  # fmt: skip
        a, b = MORE[seed]
        write_run(Path(sweep.run_of("more", seed).output_dir), "sft", {"a": a, "b": b},
                  collide=(False,) * 5 + (True,))  # fmt: skip
    return sweep, tmp_path / "out"


def test_a_continued_variant_resumes_the_shared_runs_last_checkpoint(fabricated):
    sweep, out = fabricated
    cfg = sweep.configs()["variant/more/seed1"]
    assert cfg.stages == ["sft"] and (cfg.sft.steps, cfg.sft.schedule_steps) == (300, 150)
    assert cfg.resume == str(out / "shared" / "sft" / "seed1" / "checkpoints" / "step_150")
    assert sweep.variants["more"].start == "sft" and sweep.variants["grpo"].start == "sft"


def test_a_report_of_three_seeds_pairs_per_seed_and_corrects_for_its_comparisons(fabricated):
    """``more`` vs ``grpo``: seed means 0.2, 0.3, 0.4 (the across-seeds case worked above:
    mean 0.3, s.e. 0.05774, p < 0.05, not robust). ``sft_only``: 0.5 at every scene and
    seed, s.e. 0, p 0. Two comparisons: Holm doubles the smaller p (0 x 2) and keeps the
    larger (p x 1, above the running maximum 0).
    Collision: one of six waypoints, the last, at every scene: +5.556 pp, s.e. 0."""
    sweep, out = fabricated
    report = build_report(sweep, out)
    assert report["comparisons"] == 2
    more = report["variants"]["more"]["vs_baseline"]
    assert [s["mean"] for s in more["l2_m"]["per_seed"]] == pytest.approx([0.2, 0.3, 0.4])
    assert [s["se"] for s in more["l2_m"]["per_seed"]] == pytest.approx([0.05, 0.1, 0.4])
    assert more["l2_m"]["mean"] == pytest.approx(0.3) and more["l2_m"]["se"] == pytest.approx(0.1 / math.sqrt(3))
    assert more["l2_m"]["robust"] is False and more["l2_m"]["df"] == 2
    assert more["l2_m"]["p_holm"] == pytest.approx(more["l2_m"]["p"]) and report["variants"]["more"]["significant"]
    assert more["l2_by_horizon"]["l2_1s"]["mean"] == pytest.approx(0.3)
    assert more["collision_pct"]["mean"] == pytest.approx(100 / 18) and more["collision_pct"]["se"] == 0
    only = report["variants"]["sft_only"]
    assert only["vs_baseline"]["l2_m"]["mean"] == pytest.approx(0.5) and only["vs_baseline"]["l2_m"]["p"] == 0
    assert only["significant"] and only["agrees"] == "yes"  # 0.3 - 0.2 > 0 in the paper too
    assert only["vs_baseline"]["l2_m"]["robust"] is True  # every seed 0.5 > 2 x its s.e. 0
    text = markdown(report)
    assert "3 seeds** (0, 1, 2)" in text and "makes 2 comparisons" in text and "0.306/0.306/0.139" in text
    table = [line for line in text.splitlines() if line.startswith("| ")]
    assert len({line.count("|") for line in table[: 1 + len(report["variants"])]}) == 1


def test_a_contrast_pairs_two_variants_and_joins_the_family(fabricated, tmp_path):
    """more - sft_only per seed: (0.15 - 0.5, 0.25 - 0.5) and so on, means -0.3, -0.2, -0.1
    (s.e. 0.05, 0.1, 0.4 as before): mean -0.2, s.e. 0.1 / sqrt 3, t = 3.464 with 2 dof,
    between the table's 2.920 and 4.303, so 0.05 < p < 0.10. Three comparisons now: Holm
    gives sft_only 0 x 3, more 2 p_more and the contrast max(2 p_more, p_contrast)."""
    sweep, out = fabricated
    (tmp_path / "c.yaml").write_text(SWEEP + "contrasts: {verdict: [more, sft_only]}\n")
    sweep = load_sweep(tmp_path / "c.yaml", out)
    report = build_report(sweep, out)
    c, more = report["contrasts"]["verdict"]["l2_m"], report["variants"]["more"]["vs_baseline"]["l2_m"]
    assert [s["mean"] for s in c["per_seed"]] == pytest.approx([-0.3, -0.2, -0.1])
    assert (c["mean"], c["se"]) == (pytest.approx(-0.2), pytest.approx(0.1 / math.sqrt(3)))
    assert 0.05 < c["p"] < 0.10 and report["comparisons"] == 3
    assert more["p_holm"] == pytest.approx(2 * more["p"])
    assert c["p_holm"] == pytest.approx(max(2 * more["p"], c["p"]))
    assert not report["contrasts"]["verdict"]["significant"]
    assert "| verdict | more | sft_only | -0.200 ± 0.058 |" in markdown(report)


def test_a_variant_at_one_seed_of_three_is_paired_over_its_scenes(fabricated, tmp_path):
    """``once`` runs at seed 1 only, its scenes 0.2 and 0.4 above the baseline's 0: mean
    0.3, s.e. over the two scenes 0.1 (sd 0.1414 / sqrt 2), a t test with 1 dof; the
    contrast with ``more`` (both at seed 1: 0.2 - 0.2, 0.4 - 0.4) is 0 at that seed."""
    sweep, out = fabricated
    once = "  once: {continue: sft, overrides: [sft.steps=300, sft.schedule_steps=150], group: stages, seeds: [1]}\n"
    paper = "paper: {model: M, protocol: autodrive_r2}\n"
    (tmp_path / "o.yaml").write_text(SWEEP + once + "contrasts: {same: [once, more]}\n" + paper)
    sweep = load_sweep(tmp_path / "o.yaml", out)
    write_run(Path(sweep.run_of("once", 1).output_dir), "sft", {"a": 0.2, "b": 0.4})
    report = build_report(sweep, out)
    v = report["variants"]["once"]
    assert v["seeds"] == [1] and [r["seed"] for r in v["per_seed"]] == [1]
    l2 = v["vs_baseline"]["l2_m"]
    assert (l2["mean"], l2["se"], l2["df"], l2["basis"]) == (pytest.approx(0.3), pytest.approx(0.1), 1, "scenes")
    assert l2["robust"] is None and report["comparisons"] == 4
    same = report["contrasts"]["same"]
    assert same["seeds"] == [1] and same["l2_m"]["mean"] == pytest.approx(0.0)
    text = markdown(report)
    assert "1 variants ran at fewer seeds" in text and "(M, its `autodrive_r2` protocol)" in text
    row = next(line for line in text.splitlines() if line.startswith("| once |"))
    assert row.startswith("| once | stages | 1 | ")


def test_every_run_carries_its_convergence(fabricated):
    """Loss 2 - 0.01 s logged at steps 1..150 (step 10 twice, the later record kept): the
    last 100 steps are 51..150, mean 2 - 0.01 x 100.5 = 0.995, slope -0.01; over them half
    of GRPO's groups had no reward spread (a quarter before: not counted). Held-out L2 at
    steps 50 and 150 after 50 x 0.5 = 25 s and 75 s of steps."""
    sweep, out = fabricated
    run = convergence(Path(sweep.run_of("grpo", 0).output_dir), "grpo")
    assert run["train_loss"] == {"key": "actor/pg_loss", "mean": pytest.approx(0.995),
                                 "slope_per_step": pytest.approx(-0.01), "n": 100}  # fmt: skip
    assert run["zero_spread_groups"]["mean"] == pytest.approx(0.5) and run["entropy"]["mean"] == pytest.approx(0.004)
    assert run["evals"] == [{"step": 50, "train_s": 25.0, "l2_avg": 0.3, "valid_rate": 1.0},
                            {"step": 150, "train_s": 75.0, "l2_avg": 0.0, "valid_rate": 1.0}]  # fmt: skip
    report = write_report(sweep, out)
    more = report["variants"]["more"]["per_seed"][0]
    assert more["start_point"]["train_s"] == 75.0 and more["start_point"]["l2_avg"] == 0.5
    # its lineage: the shared SFT run's curve (one evaluation, at its end), then its own
    # evaluation after its 75 s, on the clock that began with the SFT run
    assert arm_curve(more) == [(75.0, 0.5), (150.0, pytest.approx(0.2))]
    text = (out / "report.md").read_text()
    assert "| more | 0 | sft | 0.995 | -1.00e-02 | – | – | – | – |" in text
    assert "| grpo | 0 | grpo | 0.995 | -1.00e-02 | – | – | 50 % | 0.0040 |" in text
    assert (out / "convergence_stages.png").stat().st_size > 0


def test_an_evaluation_without_valid_answers_is_listed_without_l2(tmp_path):
    """The trainer logs no L2 for an evaluation with no valid answer, only its valid rate."""
    rows = [{"step": 1, "timing_s/step": 2.0}, {"step": 1, "eval/valid_rate": 0.0},
            {"step": 2, "timing_s/step": 2.0, "eval/valid_rate": 0.5, "eval/stp3/l2_avg": 0.7}]  # fmt: skip
    (tmp_path / "metrics.jsonl").write_text("\n".join(map(json.dumps, rows)))
    evals = convergence(tmp_path, "sft")["evals"]
    assert evals == [{"step": 1, "train_s": 2.0, "l2_avg": None, "valid_rate": 0.0},
                     {"step": 2, "train_s": 4.0, "l2_avg": 0.7, "valid_rate": 0.5}]  # fmt: skip


def test_plot_curves_draws_one_line_per_seed(tmp_path):
    import matplotlib.image

    path = plot_curves({"grpo": [[(0, 0.5), (10, 0.4)], [(0, 0.6), (10, 0.3)]], "sft": [[(0, 0.5)]]},
                       tmp_path / "c.png", "arms")  # fmt: skip
    assert matplotlib.image.imread(path).shape[0] > 100


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ('{"id": "a", "valid": true, "total": 1.0, "l2": [0, 0]}', "row 2: missing key 'collision'"),
        ('{"id": "a", "valid": true, "total": 1.0, "l2": [0], "collision": [0]}', "row 2: 'l2' of a valid"),
        ("{not json", "row 2: not JSON"),
    ],
)
def test_a_bad_row_is_named_with_its_file_and_row(tmp_path, line, message):
    good = {"id": "z", "valid": False, "total": 0.0, "l2": None, "collision": None}
    path = tmp_path / "per_sample.jsonl"
    path.write_text(json.dumps(good) + "\n" + line)
    with pytest.raises(ReportError, match=message) as err:
        load_rows(path)
    assert str(path) in str(err.value)


def test_report_only_reports_finished_runs_and_keeps_what_trained_them(fabricated, tmp_path, capsys):
    """--report-only rewrites the report from the runs in OUT (no Ray, no training); over
    the result file the training invocation wrote, it keeps that run's wall time and
    commit. A run without its summary is named, and nothing is reported."""
    from r2dist import results
    from r2dist.sweep.__main__ import main

    sweep, out = fabricated
    args = [str(tmp_path / "fab.yaml"), "--out", str(out), "--report-only"]
    result = tmp_path / "result.json"
    results.write(result, {"wall_s": 5888.2, "variants": {}})
    trained = results.load(result)["commit"]
    assert main([*args, "--result", str(result)]) == 0
    doc = results.load(result)
    assert doc["figures"]["wall_s"] == 5888.2 and doc["figures"]["trained_at"] == trained
    assert set(doc["figures"]["variants"]) == {"sft_only", "grpo", "more"}
    assert "| more | stages | 3 |" in (out / "report.md").read_text()
    (Path(sweep.run_of("more", 2).output_dir) / "summary.json").unlink()
    (out / "report.md").unlink()
    assert main(args) == 1
    assert "1 of 9 run(s) have not finished (variant/more/seed2)" in capsys.readouterr().err
    assert not (out / "report.md").exists()
