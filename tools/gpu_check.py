"""GPU check: r2dist's local path on one GPU (DeepSpeed learner, HF rollouts), as JSON.

Written for the lent check machine (one H100 or H200; PyTorch 2.11 + CUDA 13,
transformers 5.17, tokenizers 0.23, accelerate 1.15; no network; no vLLM, Ray,
DeepSpeed, omegaconf or wandb). Prepare the wheels it installs there, here:

    bash tools/prepare_gpu_check.sh                 # fills the git-ignored .whl/
    python tools/gpu_check.py --out /tmp/gc         # there; carry ".whl" with the call

1. install: whatever r2dist's local path and DeepSpeed import that this interpreter
   cannot import is installed from ``.whl/`` (``pip install --no-index --find-links
   .whl --no-deps``; DeepSpeed from its sdist with ``DS_BUILD_OPS=0``), r2dist itself
   with ``pip install --no-deps --no-build-isolation -e .`` (else from the repo path);
2. pipeline: ``r2dist.train.pipeline.run`` on the smoke recipe with ``runtime=local``,
   ``learner.backend=deepspeed`` (ZeRO-3, one rank), the HF rollout engine, a random
   Qwen2.5-VL the size of Qwen2.5-0.5B's text stack (hidden 896, 24 layers) and a small
   vision tower, in bf16, with r2dist's locally trained tokenizer: base eval, 1 SFT step,
   eval, 2 GRPO steps, eval; ``logging.wandb=false``; then wandb, Ray and vLLM must not
   have been imported;
3. measurement: a Learner and a RolloutWorker built from the SFT model, phase by phase
   (generate, policy and reference log-probs, one GRPO update, weight sync, generate
   again, one SFT step): seconds, tokens/s and peak CUDA memory of each, and the
   learner's log-probs of the engine's sampled tokens against the engine's own (from
   ``generate``'s logits), before the update and after the sync.

The check never moves a batch or a model itself: r2dist's workers place their models on
their device and put every tensor they build there.

Prints one JSON object, last; also writes it to OUT/gpu_check.json. Exit 0 when every
check passes, 1 when one fails, 2 when CUDA (or a package that cannot be installed) is
missing. ``--device cpu`` runs the same steps on the CPU (float32, ``--size small``: a
tiny model, under a minute on 2 cores) to test the script itself.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import importlib
import importlib.metadata
import importlib.util
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import warnings
from contextlib import contextmanager, redirect_stdout
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# (import name, distribution) that the local path needs. PROVIDED: the machine's own, not
# carried (a missing one fails the check). CARRIED: installed from .whl/ when missing.
PROVIDED = [
    ("torch", "torch"),
    ("transformers", "transformers"),
    ("tokenizers", "tokenizers"),
    ("accelerate", "accelerate"),
    ("numpy", "numpy"),
    ("PIL", "pillow"),
]
CARRIED = [
    # DeepSpeed's requirements
    ("typing_extensions", "typing-extensions"),
    ("annotated_types", "annotated-types"),
    ("typing_inspection", "typing-inspection"),
    ("pydantic_core", "pydantic-core"),
    ("pydantic", "pydantic"),
    ("hjson", "hjson"),
    ("cpuinfo", "py-cpuinfo"),
    ("einops", "einops"),
    ("packaging", "packaging"),
    ("tqdm", "tqdm"),
    ("msgpack", "msgpack"),
    ("psutil", "psutil"),
    ("ninja", "ninja"),
    # r2dist's module-level imports on the local path (recipes, SFT targets, eval plots)
    ("yaml", "pyyaml"),
    ("omegaconf", "omegaconf"),
    ("shapely", "shapely"),
    ("safetensors", "safetensors"),
    ("six", "six"),
    ("dateutil", "python-dateutil"),
    ("pyparsing", "pyparsing"),
    ("cycler", "cycler"),
    ("fontTools", "fonttools"),
    ("kiwisolver", "kiwisolver"),
    ("contourpy", "contourpy"),
    ("matplotlib", "matplotlib"),
]
BUILD_TOOLS = [("setuptools", "setuptools"), ("wheel", "wheel")]  # for the sdist build
NOT_ON_LOCAL_PATH = ("wandb", "ray", "vllm")

# model.tiny.* sizes. "full": Qwen2.5-0.5B's text stack (hidden 896, 24 layers, 14 heads of
# 64, 2 KV heads, MLP 4864) with a small vision tower; the vocabulary is r2dist's locally
# trained tokenizer's (model.tiny.vocab_size is its target), not Qwen's 151,936.
SIZES = {
    "full": {
        "hidden_size": 896,
        "num_layers": 24,
        "num_heads": 14,
        "num_kv_heads": 2,
        "intermediate_size": 4864,
        "vision_hidden_size": 256,
        "vision_depth": 4,
        "vision_heads": 4,
    },
    "small": {
        "hidden_size": 128,
        "num_layers": 2,
        "num_heads": 4,
        "num_kv_heads": 2,
        "intermediate_size": 256,
        "vision_hidden_size": 64,
        "vision_depth": 1,
        "vision_heads": 2,
    },
}

# The pipeline leg: the smoke recipe (DeepSpeed learner, 32 + 8 synthetic scenes, G = 4),
# 1 SFT step and 2 GRPO steps, a small evaluation around each stage.
PIPELINE = [
    "runtime=local",
    "model.attn_implementation=sdpa",  # what the GPU recipes run (sdpa_gqa is the CPU recipes')
    "learner.backend=deepspeed",
    "rollout.engine=hf",
    "sft.steps=1",
    "grpo.steps=2",
    "eval.enabled=true",
    "eval.num_plots=1",
    "logging.wandb=false",
    "logging.progress=false",
    "checkpoint.every_n_steps=1000",
    "checkpoint.keep_last=1",
]
# The measurement leg: P prompts x G responses of up to T new tokens at the recipe's
# sampling temperature (the engine's and the learner's log-probs are both tempered); a constant lr large enough that one
# update moves the log-probs well past the tolerance (the sync check needs that).
MEASURE = {
    "full": {"prompts": 8, "group": 8, "new_tokens": 128, "micro": 16, "eval": 8},
    "small": {"prompts": 2, "group": 4, "new_tokens": 24, "micro": 8, "eval": 2},
}


def say(message: str) -> None:
    print(f"gpu_check: {message}", file=sys.stderr, flush=True)


def gib(n: float) -> float:
    return round(n / 2**30, 3)


def clean(value):
    """JSON-safe: non-finite floats become null, tensors and numpy scalars numbers."""
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str | int):
        return value
    try:
        value = float(value)
    except (TypeError, ValueError):
        return str(value)
    return value if math.isfinite(value) else None


# ------------------------------------------------------------------ install


def importable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def r2dist_here() -> bool:
    """r2dist imports from this repository (not from another copy, nor not at all)."""
    try:
        spec = importlib.util.find_spec("r2dist")
    except (ImportError, ValueError):
        return False
    return spec is not None and spec.origin is not None and Path(spec.origin).is_relative_to(ROOT)


def pip(args: list[str], log: Path, env: dict | None = None) -> bool:
    cmd = [
        sys.executable,
        "-m",
        "pip",
        "install",
        "-q",
        "--disable-pip-version-check",
        "--no-cache-dir",
        *args,
    ]
    with log.open("a") as out:
        out.write("$ " + " ".join(cmd) + "\n")
        out.flush()
        done = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
    return done.returncode == 0


def add_path(path: Path) -> None:
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [str(path), *[p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]]
    )
    importlib.invalidate_caches()


def install(wheels: Path, work: Path, accelerator: str) -> dict:
    """Install from ``wheels`` what cannot be imported; r2dist itself last.

    Into this interpreter's environment; where that fails (read-only), into
    WORK/site, which then goes first on sys.path and PYTHONPATH.
    """
    started = time.perf_counter()
    log = work / "install.log"
    target = work / "site"
    report: dict = {"wheels": str(wheels), "installed": [], "target": None}

    def install_names(names: list[str], extra: list[str], env=None) -> None:
        base = ["--no-index", "--find-links", str(wheels), "--no-deps", *extra]
        if report["target"] is None and pip([*base, *names], log, env):
            return
        report["target"] = str(target)
        if not pip([*base, "--target", str(target), "--upgrade", *names], log, env):
            raise RuntimeError(f"pip could not install {' '.join(names)} (see {log})")
        add_path(target)

    own = [dist for module, dist in PROVIDED if not importable(module)]
    if own:
        raise RuntimeError(f"needs {', '.join(own)} (the machine's own; not carried in .whl/)")
    missing = [dist for module, dist in CARRIED if not importable(module)]
    if missing:
        if not wheels.is_dir():
            raise RuntimeError(
                f"missing {', '.join(missing)} and no {wheels}: run tools/prepare_gpu_check.sh"
            )
        install_names(missing, [])
        report["installed"] += missing
    if not importable("deepspeed"):
        tools = [dist for module, dist in BUILD_TOOLS if not importable(module)]
        if tools:
            install_names(tools, [])
            report["installed"] += tools
        # The sdist: no CUDA op is compiled (the learner steps a client torch AdamW).
        env = {**os.environ, "DS_BUILD_OPS": "0", "DS_ACCELERATOR": accelerator}
        install_names(["deepspeed"], ["--no-build-isolation"], env)
        report["installed"].append("deepspeed (sdist, DS_BUILD_OPS=0)")
    importlib.invalidate_caches()
    still = [dist for module, dist in CARRIED if not importable(module)]
    if still or not importable("deepspeed"):
        raise RuntimeError(
            f"still not importable after the install: {', '.join(still or ['deepspeed'])}"
        )
    if r2dist_here():
        report["r2dist"] = "installed from this repository"
    elif pip(["--no-deps", "--no-build-isolation", "-e", str(ROOT)], log):
        report["r2dist"] = "pip install -e (editable)"
    else:
        report["r2dist"] = "repository on sys.path (pip install -e failed, see install.log)"
    if not r2dist_here():  # an editable install's finder loads at the next start only
        add_path(ROOT)
    report["seconds"] = round(time.perf_counter() - started, 1)
    return report


# ------------------------------------------------------------------ measuring


class Phases:
    """Seconds, tokens/s and peak memory of each named phase; the watchdog names the current.

    r2dist's learner resets CUDA's peak counters at the end of its own phases (for its
    ``perf/max_memory_*`` metrics), so ``torch.cuda.reset_peak_memory_stats`` is wrapped:
    a reset first folds the peak so far into this phase's.
    """

    def __init__(self, torch, cuda: bool):
        self.torch, self.cuda = torch, cuda
        self.results: dict[str, dict] = {}
        self.current = "start"
        self._peak = [0, 0]  # allocated, reserved: the phase's peak before the last reset
        if cuda:
            reset = torch.cuda.reset_peak_memory_stats

            def folding_reset(*args, **kwargs):
                self._fold()
                return reset(*args, **kwargs)

            torch.cuda.reset_peak_memory_stats = folding_reset
            self._reset = reset

    def _fold(self) -> None:
        cuda = self.torch.cuda
        self._peak[0] = max(self._peak[0], cuda.max_memory_allocated())
        self._peak[1] = max(self._peak[1], cuda.max_memory_reserved())

    @contextmanager
    def __call__(self, name: str, tokens: list | None = None):
        """``tokens``: a one-item list the block fills with the tokens it processed."""
        torch = self.torch
        self.current = name
        if self.cuda:
            torch.cuda.synchronize()
            self._reset()
            self._peak = [0, 0]
            before = torch.cuda.memory_allocated()
        t0 = time.perf_counter()
        yield
        if self.cuda:
            torch.cuda.synchronize()
        seconds = time.perf_counter() - t0
        row: dict = {"seconds": round(seconds, 3)}
        if tokens:
            row["tokens"] = int(tokens[0])
            row["tokens_per_s"] = round(tokens[0] / seconds, 1)
        if self.cuda:
            self._fold()
            row["allocated_before_gib"] = gib(before)
            row["allocated_after_gib"] = gib(torch.cuda.memory_allocated())
            row["peak_allocated_gib"] = gib(self._peak[0])
            row["peak_reserved_gib"] = gib(self._peak[1])
        self.results[name] = row


def capture_sampler(model, torch) -> list:
    """Make ``model.generate`` also keep its raw logits (as the HF engine calls it).

    The HF engine asks ``generate`` for its output dict (its processed scores give the
    behaviour log-probs); this instance attribute adds the raw logits of every step, the
    ones the learner's log-probs are compared with. Each call appends ``[B, T_new, V]``
    float32 logits (on the CPU) to the returned list.
    """
    original = model.generate
    captured: list = []

    def generate(*args, **kwargs):
        kwargs.update(output_logits=True)
        out = original(*args, **kwargs)
        captured.append(torch.stack(out.logits, dim=1).float().cpu())
        return out

    model.generate = generate
    return captured


def sampler_logprobs(captured: list, responses: list[list[int]], torch, temperature: float) -> list:
    """log p of each sampled token under the engine's own logits at sampling time, at the
    sampling temperature (the distribution it sampled from, and the learner models)."""
    logits = torch.cat(_pad_steps(captured, torch)) / temperature
    out = []
    for row, tokens in enumerate(responses):
        ids = torch.tensor(tokens, dtype=torch.long)
        z = logits[row, : len(tokens)]
        out.append(z.gather(-1, ids[:, None]).squeeze(-1) - torch.logsumexp(z, dim=-1))
    return out


def _pad_steps(captured: list, torch) -> list:
    """Chunks of one generate call may stop at different lengths: pad them to one."""
    width = max(c.shape[1] for c in captured)
    return [
        c
        if c.shape[1] == width
        else torch.cat([c, c.new_zeros(c.shape[0], width - c.shape[1], c.shape[2])], dim=1)
        for c in captured
    ]


def abs_diff(a: list, b: list, torch) -> dict:
    x = torch.cat([t.float().cpu() for t in a])
    y = torch.cat([t.float().cpu() for t in b])
    if x.shape != y.shape:
        raise RuntimeError(f"log-prob lengths differ: {tuple(x.shape)} vs {tuple(y.shape)}")
    d = (x - y).abs()
    return {"mean": float(d.mean()), "max": float(d.max()), "tokens": int(d.numel())}


def rope_index(model, ids: list[int], types: list[int], grid, torch):
    """[3, 1, L]: transformers' own M-RoPE positions of one unpadded row (its
    ``get_rope_index``, given ``mm_token_type_ids`` where this version takes them)."""
    import inspect

    device = model.device
    kwargs = {"image_grid_thw": grid.to(device)}
    if "mm_token_type_ids" in inspect.signature(model.model.get_rope_index).parameters:
        kwargs["mm_token_type_ids"] = torch.tensor([types], device=device)
    return model.model.get_rope_index(torch.tensor([ids], device=device), **kwargs)[0]


def positions_mismatched(model, prompts: list, torch) -> int:
    """How many prompts r2dist places otherwise than transformers' get_rope_index."""
    return sum(
        not torch.equal(p.positions, rope_index(model, p.input_ids, p.mm_token_type_ids, p.image_grid_thw, torch)[:, 0].cpu())
        for p in prompts
    )


def hf_mrope_logprobs(model, prompts: list, responses: list[list[int]], temperature: float, torch) -> list:
    """log p of each response token from HF's own forward of its row alone, at the positions
    of transformers' get_rope_index: the reference for the learner's (and vLLM's) positions."""
    out = []
    with torch.no_grad():
        for p, r in zip(prompts, responses, strict=True):
            ids, types = p.input_ids + r, p.mm_token_type_ids + [0] * len(r)
            logits = model(
                input_ids=torch.tensor([ids], device=model.device),
                pixel_values=p.pixel_values.to(model.device),
                image_grid_thw=p.image_grid_thw.to(model.device),
                position_ids=rope_index(model, ids, types, p.image_grid_thw, torch),
            ).logits[0, len(p.input_ids) - 1 : len(ids) - 1].float() / temperature
            target = torch.tensor(r, device=logits.device)[:, None]
            out.append((logits.gather(-1, target).squeeze(-1) - torch.logsumexp(logits, -1)).cpu())
    return out


def count_params(model) -> dict:
    total = sum(p.numel() for p in model.parameters())
    vision = sum(p.numel() for n, p in model.named_parameters() if ".visual." in f".{n}")
    return {"total": total, "vision": vision, "text": total - vision}


def metrics_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


# ------------------------------------------------------------------ the two legs


def run_pipeline(cfg, phases: Phases) -> dict:
    """The public entry, as ``python -m r2dist.launch`` runs it."""
    from r2dist.launch import quiet_libraries

    quiet_libraries()
    from r2dist.train import pipeline

    out = Path(cfg.output_dir)
    with phases("pipeline"), (out.parent / "pipeline.log").open("w") as log, redirect_stdout(log):
        summary = pipeline.run(cfg)
    rows = metrics_rows(out / "metrics.jsonl")
    sft = [r for r in rows if "sft/loss" in r]
    grpo = [r for r in rows if "actor/pg_loss" in r]
    keep = ("step", "sft/loss", "actor/pg_loss", "actor/kl", "reward/total/mean")
    keep += ("response_length/mean",)

    def picked(row: dict) -> dict:  # timings, throughput and (GPU) memory of one step
        return {k: v for k, v in row.items() if k in keep or k.startswith(("timing_s/", "perf/"))}

    return {
        **phases.results["pipeline"],
        "stages_evaluated": sorted(summary.get("stages", {})),
        "eval_valid_rate": {
            k: v.get("valid_rate")
            for k, v in summary.get("stages", {}).items()
            if isinstance(v, dict)
        },
        "sft_steps": [picked(r) for r in sft],
        "grpo_steps": [picked(r) for r in grpo],
        "models": sorted(p.name for p in (out / "models").iterdir()),
    }


def measure(cfg, splits, model_dir: Path, sizes: dict, phases: Phases, torch) -> dict:
    """Learner and rollout worker phase by phase; the raw figures and log-prob differences."""
    from r2dist.rollout.base import SamplingParams
    from r2dist.workers.learner import GRPOBatch, Learner, LearnerSpec
    from r2dist.workers.rollout_worker import RolloutWorker

    P, G, T = sizes["prompts"], sizes["group"], sizes["new_tokens"]
    with phases("build_learner"):
        learner = Learner(cfg, LearnerSpec("grpo", model_dir, splits, ref_path=model_dir))
    with phases("build_rollout"):
        rollout = RolloutWorker(cfg, model_dir, splits)
    captured = capture_sampler(rollout.engine.model, torch)
    ids = learner.store.ids("train")[:P]
    rows = [i for i in ids for _ in range(G)]
    temp = cfg.rollout.temperature  # the learner's log-probs are tempered by it

    def sample(seed: int, name: str):
        captured.clear()
        n = [0]
        with phases(name, n):
            groups = rollout.generate(
                "train",
                ids,
                G,
                SamplingParams(temperature=temp, top_p=1.0, max_new_tokens=T, seed=seed),
            )
            responses = [g.token_ids for group in groups for g in group]
            n[0] = sum(len(r) for r in responses)
        return responses, sampler_logprobs(captured, responses, torch, temp)

    responses, engine_before = sample(0, "generate")
    batch = GRPOBatch("train", rows, responses)
    n_resp = [sum(len(r) for r in responses)]
    with phases("logprobs", n_resp):
        learner_before = learner.logprobs(batch)
    prompts = learner.store.encode("train", ids)
    hf_mrope = hf_mrope_logprobs(rollout.engine.model, [p for p in prompts for _ in range(G)], responses, temp, torch)
    with phases("ref_logprobs", n_resp):
        ref = learner.logprobs(batch, reference=True)
    # Fixed +-1 advantages: the random model's rewards are mostly equal within a group (no
    # signal), and the update must move the weights for the sync check to mean anything.
    advantages = torch.tensor([1.0 if j % 2 == 0 else -1.0 for j in range(len(rows))])
    with phases("grpo_update", n_resp):
        grpo_stats = learner.grpo_update(batch, None, ref, advantages)
    learner_after = learner.logprobs(batch)
    nbytes = [0]
    with phases("sync"):
        weights = learner.full_state_dict()
        nbytes[0] = sum(t.numel() * t.element_size() for t in weights.values())
        rollout.load_weights(weights, version=1)
        del weights
    phases.results["sync"]["gb_per_s"] = round(
        nbytes[0] / phases.results["sync"]["seconds"] / 1e9, 3
    )
    phases.results["sync"]["bytes"] = nbytes[0]
    responses2, engine_synced = sample(1, "generate_after_sync")
    learner_synced = learner.logprobs(GRPOBatch("train", rows, responses2))
    sft_ids = learner.store.ids("train")[: cfg.sft.batch_size]
    n_sft = [0]
    with phases("sft_step", n_sft):
        sft_stats = learner.sft_step("train", sft_ids)
        n_sft[0] = sft_stats.tokens
    devices = {
        "learner": str(getattr(learner, "device", next(learner.engine.model.parameters()).device)),
        "learner_reference": str(next(learner.reference.parameters()).device)
        if learner.reference is not None
        else None,
        "rollout": str(rollout.engine.model.device),
    }
    return {
        "params": count_params(rollout.engine.model),
        "vocab_size": len(learner.store.processor.tokenizer),
        "prompt_tokens_mean": round(
            sum(len(p.input_ids) for p in learner.store.encode("train", ids)) / len(ids), 1
        ),
        "devices": devices,
        "positions_mismatched": positions_mismatched(rollout.engine.model, prompts, torch),
        "grpo_update": dataclasses.asdict(grpo_stats),
        "sft_step": dataclasses.asdict(sft_stats),
        "logprob_abs_diff": {
            "engine_vs_learner": abs_diff(engine_before, learner_before, torch),
            "learner_vs_hf_mrope": abs_diff(learner_before, hf_mrope, torch),
            "update_moved": abs_diff(learner_after, learner_before, torch),
            "engine_vs_learner_after_sync": abs_diff(engine_synced, learner_synced, torch),
        },
    }


def build_config(args, out: Path):
    from r2dist.recipes import load_config

    tiny = [f"model.tiny.{k}={v}" for k, v in SIZES[args.size].items()]
    m = MEASURE[args.size]
    common = [
        *tiny,
        f"model.dtype={args.dtype}",
        # The learner at its weights' dtype, as the GPU recipes run it (the smoke recipe
        # inherits the local one's bfloat16 autocast, which the float32 check would blur).
        "learner.mixed_precision=none",
        f"data.cache_dir={out / 'data'}",
        f"eval.num_samples={m['eval']}",
        "resume=none",
    ]
    pipeline_cfg = load_config("smoke", [*PIPELINE, *common, f"output_dir={out / 'run'}"])
    measure_cfg = load_config(
        "smoke",
        [
            *PIPELINE,
            *common,
            f"output_dir={out / 'measure'}",
            f"grpo.prompts_per_step={m['prompts']}",
            f"rollout.group_size={m['group']}",
            f"rollout.max_new_tokens={m['new_tokens']}",
            f"grpo.micro_batch_size={m['micro']}",
            "grpo.lr=1.0e-4",
            "grpo.schedule=constant",
            "grpo.warmup_steps=0",
        ],
    )
    return pipeline_cfg, measure_cfg


def check(args, phases: Phases, torch) -> dict:
    import r2dist.train.prepare as prepare

    out = Path(args.out)
    result: dict = {}
    pipeline_cfg, measure_cfg = build_config(args, out)
    try:
        result["pipeline"] = run_pipeline(pipeline_cfg, phases)
        result["pipeline"]["error"] = None
    except Exception as exc:  # reported; the measurement leg still runs
        traceback.print_exc()
        result["pipeline"] = {"error": f"{type(exc).__name__}: {exc}"}
    result["imported"] = {name: name in sys.modules for name in NOT_ON_LOCAL_PATH}
    gc.collect()
    if phases.cuda:
        torch.cuda.empty_cache()
        result["cuda_allocated_after_pipeline_gib"] = gib(torch.cuda.memory_allocated())
    splits = prepare.prepare_data(measure_cfg)
    run_dir = Path(pipeline_cfg.output_dir)
    model_dir = run_dir / "models" / "sft"
    if not (model_dir / "config.json").exists():
        model_dir = Path(prepare.prepare_model(pipeline_cfg, splits, run_dir))
    result["measured_model"] = str(model_dir)
    result["measure"] = measure(measure_cfg, splits, model_dir, MEASURE[args.size], phases, torch)
    return result


def verdict(result: dict, args, phases: Phases, total_s: float) -> dict:
    diff = result["measure"]["logprob_abs_diff"]
    tol = args.tol
    devices = result["measure"]["devices"]
    stats = {**result["measure"]["grpo_update"], **result["measure"]["sft_step"]}
    pipe = result["pipeline"]
    checks = {
        "pipeline_ran": pipe.get("error") is None
        and pipe.get("stages_evaluated") == ["base", "grpo", "sft"]
        and len(pipe.get("sft_steps", [])) == 1
        and len(pipe.get("grpo_steps", [])) == 2,
        "wandb_not_imported": not result["imported"]["wandb"],
        "ray_not_imported": not result["imported"]["ray"],
        "vllm_not_imported": not result["imported"]["vllm"],
        "learner_on_device": all(
            d is None or d.startswith(args.device) for k, d in devices.items() if k != "rollout"
        ),
        "rollout_on_device": devices["rollout"].startswith(args.device),
        "losses_finite": all(
            math.isfinite(float(stats[k])) for k in ("loss", "grad_norm") if k in stats
        )
        and not any(result["measure"][k]["skipped"] for k in ("grpo_update", "sft_step")),
        "positions_are_mrope": result["measure"]["positions_mismatched"] == 0,
        "learner_agrees_with_hf_mrope": diff["learner_vs_hf_mrope"]["mean"] <= tol,
        "engine_logprobs_agree": diff["engine_vs_learner"]["mean"] <= tol,
        "update_moves_logprobs": diff["update_moved"]["mean"] > tol,
        "synced_engine_agrees": diff["engine_vs_learner_after_sync"]["mean"] <= tol,
        "within_time_budget": total_s <= args.budget,
    }
    return {"passed": all(checks.values()), "checks": checks, "tolerance": tol}


def versions() -> dict:
    out = {"python": platform.python_version()}
    for dist in (
        "torch",
        "transformers",
        "tokenizers",
        "accelerate",
        "deepspeed",
        "numpy",
        "pydantic",
        "omegaconf",
        "shapely",
        "matplotlib",
    ):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="work directory (default: a new temporary one)")
    parser.add_argument("--device", choices=("cuda", "cpu"), default="cuda")
    parser.add_argument(
        "--size",
        choices=tuple(SIZES),
        default=None,
        help="model size (default: full on cuda, small on cpu)",
    )
    parser.add_argument(
        "--dtype",
        choices=("bfloat16", "float32"),
        default=None,
        help="default: bfloat16 on cuda, float32 on cpu",
    )
    parser.add_argument(
        "--tol",
        type=float,
        default=None,
        help="mean |logp_engine - logp_learner| (default 0.05 bf16, 1e-3 fp32)",
    )
    parser.add_argument(
        "--wheels", default=str(ROOT / ".whl"), help="what prepare_gpu_check.sh made"
    )
    parser.add_argument("--no-install", action="store_true", help="skip the install step")
    parser.add_argument(
        "--budget",
        type=float,
        default=480.0,
        help="seconds the whole check may take, install included (a check)",
    )
    parser.add_argument(
        "--timeout", type=float, default=570.0, help="give up (exit 1) after this many seconds"
    )
    args = parser.parse_args(argv)
    args.size = args.size or ("full" if args.device == "cuda" else "small")
    args.dtype = args.dtype or ("bfloat16" if args.device == "cuda" else "float32")
    args.tol = args.tol if args.tol is not None else (0.05 if args.dtype == "bfloat16" else 1e-3)
    # DeepSpeed's ZeRO-3 calls these torch.distributed names at every gather: one line each.
    warnings.filterwarnings("ignore", r"`torch\.distributed\.\w+` is deprecated", FutureWarning)
    start = time.perf_counter()

    if args.device == "cpu":
        os.environ["CUDA_VISIBLE_DEVICES"] = ""  # r2dist's workers then pick the CPU
    if not importable("torch"):
        say("needs PyTorch (the GPU machine's own; it is not carried in .whl/)")
        return 2
    import torch

    if args.device == "cuda" and not torch.cuda.is_available():
        say(
            "needs CUDA (torch sees no GPU); run it on a GPU node, or use --device cpu (docs/gpu.md)"
        )
        return 2
    accelerator = "cuda" if args.device == "cuda" else "cpu"
    os.environ["DS_ACCELERATOR"] = accelerator
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    args.out = args.out or tempfile.mkdtemp(prefix="r2dist-gpu-check-")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    phases = Phases(torch, args.device == "cuda")

    def give_up() -> None:
        say(f"gave up after {args.timeout:.0f} s in phase {phases.current}")
        os._exit(1)

    watchdog = threading.Timer(args.timeout, give_up)
    watchdog.daemon = True
    watchdog.start()
    try:
        installed = (
            {"skipped": True} if args.no_install else install(Path(args.wheels), out, accelerator)
        )
    except RuntimeError as exc:
        say(str(exc))
        return 2
    result = check(args, phases, torch)
    watchdog.cancel()
    total_s = round(time.perf_counter() - start, 1)
    report = {
        **verdict(result, args, phases, total_s),
        "device": torch.cuda.get_device_name(0)
        if args.device == "cuda"
        else platform.processor() or "cpu",
        "size": args.size,
        "dtype": args.dtype,
        "versions": versions(),
        "install": installed,
        **result,
        "phases": phases.results,
        "total_s": total_s,
    }
    if args.device == "cpu":
        import resource

        report["cpu_max_rss_gib"] = gib(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
    report = clean(report)
    text = json.dumps(report, indent=1)
    (out / "gpu_check.json").write_text(text + "\n")
    print(text, flush=True)
    if not report["passed"]:
        say("failed: " + ", ".join(k for k, ok in report["checks"].items() if not ok))
    return 0 if report["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
