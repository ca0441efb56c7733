"""python -m r2dist.sweep: the sweep file's errors, the paper sweeps' dry runs, and a real
sweep on Ray Tune (smoke recipe) that is killed, resumed and reported."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from r2dist.recipes import load_config
from r2dist.sweep.__main__ import main
from r2dist.sweep.report import train_compute
from r2dist.sweep.runner import trial_resources
from r2dist.sweep.spec import SweepError, load_sweep

REPO = Path(__file__).resolve().parent.parent
SMOKE = REPO / "tests" / "sweep_smoke.yaml"
TIMEOUT_S = 900


@pytest.mark.parametrize("name", ["paper", "paper_small"])
def test_the_paper_sweeps_resolve_every_run(name, capsys):
    assert main([str(REPO / "recipes" / "sweeps" / f"{name}.yaml"), "--dry-run", "--out", "/tmp/x"]) == 0
    out = capsys.readouterr().out
    sweep = load_sweep(REPO / "recipes" / "sweeps" / f"{name}.yaml", "/tmp/x")
    assert f"{len(sweep.shared_runs) + len(sweep.variant_runs)} runs; baseline sft_grpo" in out
    for variant in ("no_pos", "beta_0.02", "G2", "grpo_no_reflection", "sft_only"):
        assert variant in sweep.variants
    no_pos = sweep.configs()["variant/no_pos/seed0"]
    assert no_pos.reward.weights["pos"] == 0 and no_pos.stages == ["grpo"]
    assert no_pos.model.name_or_path == "/tmp/x/shared/sft/seed0/models/sft"


def test_the_rl_vs_sft_sweep_starts_every_arm_from_the_plateau_model(capsys):
    """Each arm starts from the same seed's sft_4000: GRPO from its export, sft_more from
    its last checkpoint with the schedule kept (4000 steps, lr at its floor after)."""
    path = REPO / "recipes" / "sweeps" / "rl_vs_sft.yaml"
    assert main([str(path), "--dry-run", "--out", "/tmp/x"]) == 0
    assert "15 runs; baseline sft_4000" in capsys.readouterr().out
    sweep = load_sweep(path, "/tmp/x")
    configs = sweep.configs()
    assert sweep.seeds == [0, 1, 2] and all(c.learner.prefix_sharing for c in configs.values())
    plateau = "/tmp/x/shared/sft_4000/seed2"
    assert configs["shared/sft_4000/seed1"].eval.every_n_steps == 1000  # the plateau's curve
    more, restart = configs["variant/sft_more/seed2"], configs["variant/sft_restart/seed2"]
    assert more.resume == f"{plateau}/checkpoints/step_4000" and more.stages == ["sft"]
    assert (more.sft.steps, more.sft.schedule_steps, more.sft.lr) == (4600, 4000, restart.sft.lr)
    assert restart.model.name_or_path == f"{plateau}/models/sft" and restart.stages == ["sft"]
    assert (restart.resume, restart.sft.steps, restart.sft.schedule_steps) == ("auto", 600, 0)
    assert configs["variant/grpo_lr6e-5/seed2"].grpo.lr == 6e-5
    assert configs["variant/grpo/seed2"].model.name_or_path == f"{plateau}/models/sft"
    assert {a for a, _ in sweep.contrasts.values()} == {"grpo", "grpo_lr6e-5"}
    assert {b for _, b in sweep.contrasts.values()} == {"sft_more", "sft_restart"}


def test_a_trial_reserves_the_sweeps_cpus_per_trial_even_below_one():
    """Three trials on two cores need 0.66 CPU each: a floor of one CPU would queue the
    third and leave a core idle while the first two run."""
    assert trial_resources(load_config("local", []), 0.66) == {"cpu": 0.66}
    assert trial_resources(load_config("local", ["runtime=ray"]), 2.0) == {"cpu": 2.0}


def test_the_follow_up_sweeps_train_their_start_models_as_rl_vs_sft_does():
    """The levers and plateau sweeps train rl_vs_sft's plateau model at seed 0 with the
    same config (so the levers start where rl_vs_sft's arms did, and a copy of its run is
    found finished); the plateau sweep doubles it; the format
    base starts GRPO and more SFT from one short SFT stage's model, per seed."""
    sweeps = REPO / "recipes" / "sweeps"
    main_configs = load_sweep(sweeps / "rl_vs_sft.yaml", "/tmp/x").configs()
    levers = load_sweep(sweeps / "rl_vs_sft_levers.yaml", "/tmp/x")
    configs = levers.configs()
    assert levers.seeds == [0] and configs["shared/sft_4000/seed0"] == main_configs["shared/sft_4000/seed0"]
    assert configs["variant/grpo/seed0"] == main_configs["variant/grpo/seed0"]
    assert {n for n, v in levers.variants.items() if v.group == "levers"} == {
        "grpo", "lever_G16", "lever_kl0", "lever_pos_only", "lever_temp1.0", "lever_lr2e-4"}
    assert configs["variant/lever_G16/seed0"].rollout.group_size == 16
    assert configs["variant/lever_pos_only/seed0"].reward.weights == {"pos": 1.0, "ste": 0, "vel": 0, "tem": 0}
    plateau = load_sweep(sweeps / "rl_vs_sft_plateau.yaml", "/tmp/x").configs()
    assert plateau["shared/sft_4000/seed0"] == main_configs["shared/sft_4000/seed0"]
    assert plateau["shared/sft_8000/seed0"].sft.steps == 8000 and list(plateau) == [
        "shared/sft_8000/seed0", "shared/sft_4000/seed0"]  # the variants are their rows, no runs
    fmt = load_sweep(sweeps / "rl_without_sft.yaml", "/tmp/x")
    configs = fmt.configs()
    short = "/tmp/x/shared/sft_format/seed1"
    assert fmt.seeds == [0, 1, 2] and configs["shared/sft_format/seed1"].sft.steps == 120
    assert configs["variant/format_grpo/seed1"].model.name_or_path == f"{short}/models/sft"
    assert configs["variant/format_grpo/seed1"].stages == ["grpo"]
    fmt_sft = configs["variant/format_sft/seed1"]
    assert fmt_sft.model.name_or_path == f"{short}/models/sft" and (fmt_sft.stages, fmt_sft.sft.steps) == (["sft"], 600)
    assert fmt.contrasts == {"format_grpo_vs_format_sft": ("format_grpo", "format_sft")}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("name: a\nrecipe: local\nbaseline: b\nvariants: {b: {from: nope}}", "from 'nope' is not a shared stage"),
        ("name: a\nrecipe: local\nbaseline: c\nvariants: {b: {}}", "baseline 'c' is not a variant"),
        ("name: a\nrecipe: local\nbaseline: b\nvariants: {b: {overides: []}}", "unknown key(s) ['overides']"),
        ("name: a\nrecipe: local\nbaseline: b\nvariants: {b: {overrides: [grpo.stepz=3]}}", "variant/b/seed0"),
        ("recipe: local\nbaseline: b\nvariants: {b: {}}", "missing key 'name'"),
        ("name: a\nrecipe: local\nbaseline: b\nmax_concurrent: 0\nvariants: {b: {}}", "max_concurrent must be"),
        ("name: a\nrecipe: local\nbaseline: b\ncpus_per_trial: two\nvariants: {b: {}}", "cpus_per_trial must"),
        ("name: a\nrecipe: local\nbaseline: b\nshared: {s: {}}\nvariants: {b: {from: s, continue: s}}",
         "from and continue exclude each other"),
        ("name: a\nrecipe: local\nbaseline: b\nvariants: {b: {continue: nope}}", "continue 'nope' is not a shared"),
        ("name: a\nrecipe: local\nbaseline: b\ncontrasts: {v: [b, c]}\nvariants: {b: {}}", "contrasts.v: two variants"),
        ("name: a\nrecipe: local\nseeds: [0, 1]\nbaseline: b\nvariants: {b: {seeds: [0]}}",
         "the baseline 'b' runs every seed of the sweep ([0, 1])"),
        ("name: a\nrecipe: local\nseeds: [0, 1]\nbaseline: b\nvariants: {b: {}, c: {seeds: [2]}}",
         "variants.c: seeds must be a non-empty list of the sweep's seeds [0, 1]; got [2]"),
        ("name: a\nrecipe: local\nseeds: [0, 1]\nbaseline: b\nshared: {s: {seeds: [0]}}\n"
         "variants: {b: {}, c: {from: s, seeds: [0, 1]}}", "variants.c: seeds [1] are not among the seeds of from 's'"),
        ("name: a\nrecipe: local\nseeds: [0, 1]\nbaseline: b\ncontrasts: {v: [c, d]}\n"
         "variants: {b: {}, c: {seeds: [0]}, d: {seeds: [1]}}", "contrasts.v: c and d share no seed"),
    ],
)
def test_a_bad_sweep_file_names_the_entry(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(SweepError) as err:
        load_sweep(path, tmp_path).configs()
    assert message in str(err.value) and str(path) in str(err.value)


def test_an_entry_with_its_own_seeds_runs_at_those_only(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(
        "name: a\nrecipe: local\nseeds: [0, 1, 2]\nbaseline: b\n"
        "shared: {s: {overrides: ['stages=[sft]'], seeds: [2, 0]}}\n"
        "variants: {b: {}, c: {from: s, seeds: [2]}, d: {shared: s}}\n"
    )
    sweep = load_sweep(path, tmp_path)
    assert [r.key for r in sweep.shared_runs] == ["shared/s/seed0", "shared/s/seed2"]
    assert [r.key for r in sweep.variant_runs] == [f"variant/b/seed{k}" for k in range(3)] + ["variant/c/seed2"]
    assert sweep.seeds_of("c") == [2] and sweep.seeds_of("d") == [0, 2] and sweep.seeds_of("b") == [0, 1, 2]


def test_the_sweep_file_sizes_its_trials_and_the_command_line_wins(tmp_path, monkeypatch):
    sweep = load_sweep(REPO / "recipes" / "sweeps" / "paper_small.yaml", tmp_path)
    assert (sweep.max_concurrent, sweep.cpus_per_trial) == (3, 0.66)
    assert (load_sweep(SMOKE, tmp_path).max_concurrent, load_sweep(SMOKE, tmp_path).cpus_per_trial) == (1, 2.0)
    seen = {}
    monkeypatch.setattr("r2dist.sweep.runner.run_sweep", lambda s, out, n, cpus: seen.update(n=n, cpus=cpus))
    monkeypatch.setattr("r2dist.sweep.report.write_report", lambda s, out: {"variants": {}, "plots": []})
    (tmp_path / "report.md").write_text("")
    main([str(SMOKE), "--out", str(tmp_path), "--max-concurrent", "3"])
    assert seen == {"n": 3, "cpus": 2.0}


def test_train_compute_counts_a_step_logged_twice_once(tmp_path):
    rows = [
        {"step": 1, "timing_s/step": 2.0, "perf/tokens_per_s": 100.0},
        {"step": 2, "timing_s/step": 9.0, "perf/tokens_per_s": 100.0},  # lost to a kill
        {"step": 2, "timing_s/step": 3.0, "perf/tokens_per_s": 50.0},  # re-run after resume
        {"step": 2, "eval/valid_rate": 1.0},
    ]
    path = tmp_path / "metrics.jsonl"
    path.write_text("\n".join(json.dumps(r) for r in rows))
    assert train_compute(path) == {"train_steps": 2, "train_s": 5.0, "train_tokens": 350.0}
    assert train_compute(tmp_path / "absent.jsonl")["train_steps"] == 0


def sweep_command(out: Path) -> list[str]:
    return [sys.executable, "-m", "r2dist.sweep", str(SMOKE), "--out", str(out), "--cpus-per-trial", "1"]


def env() -> dict[str, str]:
    return {**os.environ, "WANDB_MODE": "offline", "HF_HUB_OFFLINE": "1", "RAY_AUTH_MODE": "disabled"}


@pytest.mark.slow
def test_a_killed_sweep_resumes_keeps_finished_trials_and_reports(tmp_path):
    out = tmp_path / "sweep"
    first = out / "trials" / "grpo" / "seed0" / "summary.json"
    proc = subprocess.Popen(
        sweep_command(out), cwd=REPO, env=env(), start_new_session=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.monotonic() + TIMEOUT_S
    try:
        while not first.exists() and not (out / "trials" / "beta_0.02" / "seed0" / "summary.json").exists():
            assert proc.poll() is None, "the sweep ended before the kill point"
            assert time.monotonic() < deadline
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    # A trial whose run had finished when the sweep died: its model is not trained again
    # (Tune may start the trial again; the r2dist run inside finds every phase done).
    finished = next(p for p in (out / "trials").glob("*/seed0/models/grpo/model.safetensors"))
    stamp = finished.stat().st_mtime_ns
    done = subprocess.run(sweep_command(out), cwd=REPO, env=env(), capture_output=True, text=True, timeout=TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    assert finished.stat().st_mtime_ns == stamp
    report = json.loads((out / "report.json").read_text())
    assert set(report["variants"]) == {"sft_only", "grpo", "beta_0.02"}
    base = report["variants"]["grpo"]["vs_baseline"]
    assert base["reward"]["mean"] == 0.0 and base["reward"]["n"] == 8  # the smoke recipe's 8 scenes
    assert report["variants"]["sft_only"]["figures"]["valid_rate"] is not None
    assert "| beta_0.02 | beta |" in (out / "report.md").read_text()
    results = [json.loads(p.read_text().splitlines()[-1]) for p in (out / "tune").glob("*/*/result.json")]
    assert results and {r["torch_threads"] for r in results} == {1}  # --cpus-per-trial 1
    grpo = report["variants"]["grpo"]["figures"]
    assert grpo["train_steps"] == 2 and grpo["train_s"] > 0  # the smoke recipe's 2 GRPO steps
    assert sorted(p.name for p in out.glob("ablation_*.png")) == ["ablation_beta.png", "ablation_stages.png"]


@pytest.mark.slow
def test_an_interrupted_sweep_stops_before_its_next_phase(tmp_path):
    """Ctrl+C in the shared phase: Tune saves its state and returns without an error, and
    the sweep must stop rather than start variants whose start models were never written."""
    slow = tmp_path / "slow.yaml"  # a shared stage long enough to interrupt mid-training
    slow.write_text(SMOKE.read_text().replace('["stages=[sft]"]', '["stages=[sft]", sft.steps=400]'))
    out = tmp_path / "sweep"
    metrics = out / "shared" / "sft" / "seed0" / "metrics.jsonl"
    proc = subprocess.Popen(
        [*sweep_command(out)[:3], str(slow), *sweep_command(out)[4:]], cwd=REPO, env=env(),
        start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + TIMEOUT_S
    try:
        while not (metrics.exists() and metrics.read_text().strip()):
            assert proc.poll() is None and time.monotonic() < deadline, "the shared stage never trained"
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)  # the driver only, as Tune's message asks
        _, stderr = proc.communicate(timeout=TIMEOUT_S)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # any Ray process left behind
    assert proc.returncode == 1, stderr[-3000:]
    assert "sweep phase 'shared' was interrupted with 1 of 1 run(s) unfinished (shared/sft/seed0)" in stderr
    assert not (out / "trials").exists() and not (out / "tune" / "variants").exists()


def test_resuming_an_edited_sweep_names_the_changed_runs_instead_of_running_the_old_ones(tmp_path):
    from r2dist.sweep.runner import SweepRunError, _check_unchanged, _runs_file

    path = tmp_path / "tune" / "variants"
    path.parent.mkdir()
    old = [{"key": "variant/a/seed0", "recipe": "local", "overrides": ["x=1"]}]
    _runs_file(path).write_text(json.dumps(old))
    _check_unchanged(path, old)  # the same runs: restored
    new = [{"key": "variant/a/seed0", "recipe": "local", "overrides": ["x=2"]}]
    with pytest.raises(SweepRunError, match=r"variant/a/seed0.*delete"):
        _check_unchanged(path, new)


def test_the_report_table_shows_the_seed_spread_with_several_seeds():
    from r2dist.sweep.report import markdown

    figures = {k: 0.5 for k in ("l2_1s", "l2_2s", "l2_3s", "l2_avg", "collision_avg", "reward")}
    stat = {"mean": 0.0, "se": 0.01, "n": 10, "ci": [-0.02, 0.02], "p_holm": 1.0, "robust": False,
            "per_seed": [{"mean": 0.01, "se": 0.02}, {"mean": -0.01, "se": 0.02}]}  # fmt: skip
    variant = {
        "group": "g", "paper_l2": None, "paper_direction": None, "agrees": None, "significant": False,
        "figures": {**figures, "l2_avg_seed_std": 0.123, "train_steps": 100, "train_s": 300.0},
        "vs_baseline": {"reward": stat, "l2_m": stat, "collision_pct": stat},
        "per_seed": [],
    }  # fmt: skip
    report = {"baseline": "b", "alpha": 0.05, "comparisons": 1, "contrasts": {},
              "paired_on": {"waypoint_weights": [1 / 6] * 6}}  # fmt: skip
    one = markdown({**report, "seeds": [0], "variants": {"b": variant}})
    two = markdown({**report, "seeds": [0, 1], "variants": {"b": variant, "v": variant}})
    assert "seed s.d." not in one and "| 0.123 |" not in one and "One seed only" in one
    assert "L2 avg seed s.d." in two and "| 0.500 | 0.123 |" in two and "2 seeds" in two
    assert "| +0.010 ± 0.020 / -0.010 ± 0.020 | no |" in two  # v's per-seed figures, not robust
    table = [line for line in two.splitlines() if line.startswith("|")][:4]
    assert all(line.count("|") == table[0].count("|") for line in table)


def test_every_variant_is_scored_with_the_baselines_reward():
    from r2dist.config import RewardConfig
    from r2dist.sweep.report import rescore

    terms = {"pos": 2.0, "ste": 0.5, "vel": 1.0, "tem": 0.5}
    rows = {
        "a": {"valid": True, "format": 1.0, "total": 9.9, **terms},
        "b": {"valid": False, "format": 0.0, "total": 9.9, **{k: 0.0 for k in terms}},
    }
    rescore(rows, RewardConfig())  # weights 1 each, 1 / (1 + P), plus the format reward
    assert rows["a"]["total"] == pytest.approx(1.0 + 1.0 / (1.0 + 4.0))
    assert rows["b"]["total"] == 0.0
    rescore(rows, RewardConfig(weights={"pos": 0.0}))  # a no_pos variant's own reward
    assert rows["a"]["total"] == pytest.approx(1.0 + 1.0 / (1.0 + 2.0))


def test_a_direction_counts_only_below_the_level_after_holm():
    from r2dist.sweep.report import significant

    assert significant({"mean": 0.03, "se": 0.01, "p": 0.003, "p_holm": 0.049})
    assert not significant({"mean": 0.03, "se": 0.01, "p": 0.003, "p_holm": 0.05})
    assert not significant({"mean": 0.5, "se": None, "p": None, "p_holm": None})


def _checkpoint(run: Path, step: int) -> Path:
    """A complete SFT checkpoint of ``run`` at ``step`` (its files as the trainer marks them)."""
    from r2dist.train.checkpoint import COMPLETE, STATE_FILE

    path = run / "checkpoints" / f"step_{step}"
    path.mkdir(parents=True)
    (path / STATE_FILE).write_text(json.dumps({"stage": "sft", "stage_step": step, "global_step": step}))
    (path / COMPLETE).write_text("ok\n")
    return path


def test_a_restarted_continue_trial_resumes_the_run_it_began(tmp_path):
    """A ``continue`` variant's trial passes resume=PATH each time Tune starts it; the second
    time its directory already began from PATH: it continues (from PATH while it has no
    checkpoint of its own, then from its newest), while another run's PATH is still refused."""
    from r2dist.recipes import load_config
    from r2dist.train.checkpoint import RunProgress
    from r2dist.train.errors import RunError
    from r2dist.train.start import plan

    theirs, out = _checkpoint(tmp_path / "shared", 150), tmp_path / "trial"
    cfg = load_config("smoke", ["stages=[sft]", "sft.steps=300", f"resume={theirs}", f"output_dir={out}"])
    first = plan(cfg, out)
    assert first.origin and first.checkpoint == theirs and first.skip == ("eval_base",)
    out.mkdir()
    RunProgress(out).start_from(theirs, None, first.skip)  # what the run records, then it is killed
    again = plan(cfg, out)
    assert again.checkpoint == theirs and not again.origin and again.state.stage_step == 150
    own = _checkpoint(out, 200)
    assert plan(cfg, out).checkpoint == own
    other = _checkpoint(tmp_path / "other", 150)
    with pytest.raises(RunError, match="already holds a run"):
        plan(load_config("smoke", ["stages=[sft]", f"resume={other}", f"output_dir={out}"]), out)


def test_schedule_steps_keeps_a_continued_runs_lr_at_its_schedules_end():
    """sft.steps 1200 with sft.schedule_steps 600: the cosine decays over 600 steps, so at
    step 600 and after the factor is the floor: 0.1 + 0.9 x 0.5 x (1 + cos pi) = 0.1."""
    from r2dist.recipes import load_config
    from r2dist.workers.learner import stage_optim_spec
    from r2dist.workers.train_engine import lr_factor

    spec = stage_optim_spec(load_config("local", ["sft.steps=1200", "sft.schedule_steps=600"]), "sft")
    assert spec.total_steps == 600
    assert lr_factor(spec, 600) == lr_factor(spec, 1199) == pytest.approx(0.1)
    assert lr_factor(spec, 310) == pytest.approx(0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 290 / 580)))
    assert stage_optim_spec(load_config("local", ["sft.steps=1200"]), "sft").total_steps == 1200
    with pytest.raises(ValueError, match="sft.schedule_steps"):
        load_config("local", ["sft.schedule_steps=-1"])
