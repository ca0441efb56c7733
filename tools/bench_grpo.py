"""One GRPO step: r2dist's local runtime against TRL's GRPOTrainer, same work, same run.

    python tools/bench_grpo.py [--steps 10] [--warmup 3] [--order interleaved|sequential]
                               [--override KEY=VALUE ...] [--profile-steps 2]

Held equal (the table's header repeats it):

- Model: the ``local`` recipe's tiny Qwen2.5-VL, built by ``build_tiny`` (random
  weights, a tokenizer trained on the prompts) into one HF directory. r2dist's learner,
  reference and rollout copies and TRL's policy and reference (TRL rebuilds it from
  the path when beta > 0) all load it, in float32 with SDPA attention.
- Inputs: image + text on both sides. r2dist has no text-only path (every prompt
  carries its camera image), so TRL gets images too, through a Qwen2.5-VL processor
  made of the same tokenizer (left padding, as TRL's own loader sets) and PIL image
  processor: the stock one needs torchvision for its video half, which this stack
  cannot install. Before timing, the tool checks that both sides turn step 0's
  prompts into identical token ids and pixel values.
- Prompts: step k of both sides reads the P samples r2dist's ``step_ids`` picks for
  step k (TRL in that order, ``shuffle_dataset=False``); no prompt comes back, so
  r2dist's prompt-encoding cache helps only within a step.
- Work: P prompts x G samples of exactly T new tokens (min_new_tokens = max_new_tokens,
  the vision tokens suppressed; every length is checked), the same temperature and
  top_p, micro-batches of M rows in every learner forward (r2dist
  ``grpo.micro_batch_size``; TRL ``per_device_train_batch_size`` with P*G/M
  accumulation steps), beta with the k3 KL, clip 0.2, the seq-mean-token-mean loss
  (TRL ``loss_type="grpo"``), group-std advantages, one iteration, AdamW at the same
  constant lr, weight decay and clipping norm, no gradient checkpointing, no bf16.
- Reward: r2dist's own (``load_reward_fn``), wrapped in TRL's reward signature.
- Threads: ``torch.set_num_threads(--threads)`` for the whole process.

What differs is each system's own design: r2dist runs its controller ``grpo_step``
over the workers ``runtime=local`` builds (the local recipe's plain-torch learner, a
separate rollout copy re-synced after every update, and, with one update per batch,
the old-policy log-probs taken from the update's own forward); TRL generates with the
model it trains. ``--override learner.backend=deepspeed`` times the ZeRO-3 learner in a
world of one instead (its engine replaces ``torch.nn.functional.linear`` process-wide,
so the tool restores the stock one around TRL's steps).

Timing: r2dist's whole ``grpo_step`` (rollout, reward, advantages, old and reference
log-probs, update, weight sync); TRL's step from ``on_step_begin`` to ``on_step_end``.
By default the two alternate (TRL step k, then r2dist step k; never at once), so load
from other jobs on a shared machine falls on both alike. Medians over the steps after
the warm-up. ``--profile-steps`` more r2dist steps then run under cProfile, untimed.
The last line of output is a JSON object with ``r2dist_step_s``, ``trl_step_s`` and
``ratio`` (r2dist / TRL).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import platform
import pstats
import shutil
import statistics
import sys
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import torch
from transformers import TrainerCallback

from r2dist.config import Config
from r2dist.data.io import Dataset, load_dataset
from r2dist.data.prompts import build_prompt_text
from r2dist.recipes import RecipeError, load_config
from r2dist.train.data_order import step_ids
from r2dist.train.grpo import grpo_step
from r2dist.train.prepare import prepare_model, synthetic_split

PHASES = ("rollout", "reward", "ref", "update", "sync")
STOCK_LINEAR = torch.nn.functional.linear  # taken before any DeepSpeed engine exists


class BenchError(RuntimeError):
    """The two sides did not do the same work; the message says how."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        print(f"bench_grpo: {message}", file=sys.stderr)
        sys.exit(2)


@dataclass
class Setup:
    cfg: Config
    model_dir: Path
    train_dir: Path
    train: Dataset
    steps: int  # warm-up + timed steps of each side (the profiled ones come after)


@dataclass
class Timings:
    """Per step of one side: seconds, seconds by phase, generated tokens."""

    step: list[float] = field(default_factory=list)
    phases: dict[str, list[float]] = field(default_factory=dict)
    tokens: list[int] = field(default_factory=list)

    def add(self, seconds: float, phases: dict[str, float], tokens: int) -> None:
        self.step.append(seconds)
        self.tokens.append(tokens)
        for name, value in phases.items():
            self.phases.setdefault(name, []).append(value)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = _Parser(description=__doc__.splitlines()[0])
    for name, default, text in [
        ("steps", 10, "timed steps per side"),
        ("warmup", 3, "untimed steps per side before them"),
        ("prompts", 8, "P: prompts per step"),
        ("group", 8, "G: samples per prompt"),
        ("tokens", 64, "T: new tokens per sample (fixed)"),
        ("micro-batch", 16, "M: rows per learner forward"),
        ("threads", 2, "torch threads"),
        ("seed", 0, "seed of the data, the model and sampling"),
        ("profile-steps", 2, "untimed r2dist steps under cProfile afterwards"),
    ]:
        p.add_argument(f"--{name}", type=int, default=default, help=text)
    p.add_argument("--beta", type=float, default=0.04, help="KL coefficient")
    p.add_argument("--lr", type=float, default=1e-5, help="constant learning rate")
    p.add_argument("--order", choices=("interleaved", "sequential"), default="interleaved")
    p.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                   help="an extra r2dist config override, e.g. learner.backend=deepspeed")  # fmt: skip
    p.add_argument("--work-dir", type=Path, default=Path("outputs/bench_grpo"))
    args = p.parse_args(argv)
    for name in ("steps", "prompts", "tokens", "micro_batch", "threads"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1")
    if args.group < 2 or args.warmup < 0 or args.profile_steps < 0:
        p.error("--group must be at least 2; --warmup and --profile-steps at least 0")
    if (args.prompts * args.group) % args.micro_batch:
        p.error(f"--micro-batch {args.micro_batch} must divide P x G = {args.prompts * args.group}")
    return args


def r2dist_config(args: argparse.Namespace) -> Config:
    """The ``local`` recipe set to this benchmark's shape (``--override`` comes last)."""
    total = args.warmup + args.steps + args.profile_steps
    work = args.work_dir.resolve()
    fixed = {
        "seed": args.seed,
        "output_dir": work / "r2dist",
        "data.cache_dir": work / "data",
        "data.synthetic_train": args.prompts * total,
        "rollout.group_size": args.group,
        "rollout.max_new_tokens": args.tokens,
        "grpo.prompts_per_step": args.prompts,
        "grpo.micro_batch_size": args.micro_batch,
        "grpo.lr": args.lr,
        "grpo.schedule": "constant",
        "grpo.warmup_steps": 0,
        "grpo.steps": total,
        "algorithm.kl_coef": args.beta,
        "algorithm.num_iterations": 1,
        "model.dtype": "float32",
        "model.gradient_checkpointing": "false",
    }
    return load_config("local", [*(f"{k}={v}" for k, v in fixed.items()), *args.override])


def prepare(args: argparse.Namespace, cfg: Config) -> Setup:
    """The prompts (each step its own) and a fresh tiny model that always emits T tokens."""
    from transformers import GenerationConfig

    d = cfg.data
    train_dir = synthetic_split(
        Path(d.cache_dir), d.synthetic_train, d.synthetic_seed, d.image_size
    )
    out = Path(cfg.output_dir)
    shutil.rmtree(out / "models", ignore_errors=True)
    model_dir = Path(prepare_model(cfg, {"train": train_dir}, out))
    gen = GenerationConfig.from_pretrained(model_dir)
    gen.min_new_tokens = args.tokens  # r2dist's HF engine takes it from here
    gen.save_pretrained(model_dir)
    return Setup(cfg, model_dir, train_dir, load_dataset(train_dir), args.warmup + args.steps)


@contextmanager
def linear_as(fn):
    saved, torch.nn.functional.linear = torch.nn.functional.linear, fn
    try:
        yield
    finally:
        torch.nn.functional.linear = saved


class R2distSide:
    """r2dist's workers as ``runtime=local`` builds them, driven by ``grpo_step``.

    A ZeRO-3 DeepSpeed engine replaces ``torch.nn.functional.linear`` process-wide with
    its own autograd function (so every nn.Linear, the rollout and reference copies
    too, goes through it). r2dist's steps run with that replacement, as in a real local
    run; between them it is undone, so that TRL runs on stock PyTorch.
    """

    def __init__(self, setup: Setup):
        from r2dist.runtime.local import LocalRuntime

        runtime = LocalRuntime(setup.cfg, {"train": setup.train_dir})
        learner = runtime.learner("grpo", setup.model_dir, setup.model_dir)
        self.workers = (runtime.rollout(setup.model_dir), runtime.reward(), learner)
        self.ctx = SimpleNamespace(cfg=setup.cfg, train=setup.train)  # all grpo_step reads
        self.timings = Timings()
        self.linear = torch.nn.functional.linear
        self.patches_linear = self.linear is not STOCK_LINEAR
        torch.nn.functional.linear = STOCK_LINEAR

    def step(self, k: int) -> None:
        with linear_as(self.linear):
            start = time.perf_counter()
            metrics, scored = grpo_step(self.ctx, self.workers, k)
            seconds = time.perf_counter() - start
        phases = {p: metrics[f"timing_s/{p}"] for p in PHASES}
        self.timings.add(seconds, phases, sum(len(g.token_ids) for _, g, _ in scored))
        print(f"r2dist step {k}: {seconds:.3f} s", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- TRL


def trl_processor(model_dir: Path):
    """Qwen2.5-VL's processor from the saved tokenizer and PIL image processor."""
    from transformers import AutoTokenizer, Qwen2_5_VLProcessor
    from transformers.models.qwen2_vl import Qwen2VLImageProcessorPil

    class ImageOnlyProcessor(Qwen2_5_VLProcessor):
        def check_argument_for_proper_class(self, argument_name, argument):
            if argument_name == "video_processor" and argument is None:
                return None
            return super().check_argument_for_proper_class(argument_name, argument)

    tok = AutoTokenizer.from_pretrained(str(model_dir), padding_side="left")
    images = Qwen2VLImageProcessorPil.from_pretrained(str(model_dir))
    return ImageOnlyProcessor(images, tok, None, chat_template=tok.chat_template)


def trl_dataset(setup: Setup):
    """Rows in r2dist's step order: step k reads rows [k*P, (k+1)*P)."""
    from datasets import Dataset as HFDataset
    from PIL import Image

    cfg, d, by_id = setup.cfg, setup.cfg.data, setup.train.by_id()
    ids = [s.id for s in setup.train.samples]
    rows = []
    for k in range(setup.steps):
        for sid in step_ids(ids, cfg.grpo.prompts_per_step, cfg.seed, "grpo", k):
            s = by_id[sid]
            with Image.open(setup.train.root / s.image) as im:
                image = im.convert("RGB")
            text = build_prompt_text(s, d.prompt_style, d.decimals, d.scene_hints)
            rows.append(
                {"prompt": [{"role": "user", "content": text}], "image": image, "sample_id": sid}
            )
    return HFDataset.from_list(rows)


def trl_reward(setup: Setup):
    """r2dist's reward function in TRL's signature: one float per completion."""
    from r2dist.rewards.loader import load_reward_fn

    reward_fn, by_id = load_reward_fn(setup.cfg.reward), setup.train.by_id()

    def r2dist_reward(prompts, completions, sample_id, **kwargs):
        texts = [c[-1]["content"] if isinstance(c, list) else c for c in completions]
        return [float(r) for r in reward_fn(texts, [by_id[i] for i in sample_id]).reward]

    return r2dist_reward


def trl_trainer(args: argparse.Namespace, setup: Setup, processor, clock: StepClock):
    from trl import GRPOConfig, GRPOTrainer

    from r2dist.models.loading import load_processor

    class TimedGRPOTrainer(GRPOTrainer):
        """Tells ``clock`` the rollout's time and the rollout+scoring's (reward, reference)."""

        def _generate(self, prompts):
            start = time.perf_counter()
            out = super()._generate(prompts)
            clock.phase("rollout", time.perf_counter() - start, sum(len(c) for c in out[1]))
            return out

        def _generate_and_score_completions(self, inputs):
            start = time.perf_counter()
            out = super()._generate_and_score_completions(inputs)
            clock.phase("rollout+score", time.perf_counter() - start)
            return out

    cfg, P, G, T, M = setup.cfg, args.prompts, args.group, args.tokens, args.micro_batch
    banned = load_processor(setup.model_dir, cfg.model).banned_token_ids
    batch = dict(per_device_train_batch_size=M, gradient_accumulation_steps=P * G // M)
    sampling = dict(num_generations=G, max_completion_length=T, top_k=0, top_p=cfg.rollout.top_p)
    sampling.update(temperature=cfg.rollout.temperature, shuffle_dataset=False)
    sampling["generation_kwargs"] = {"min_new_tokens": T, "suppress_tokens": banned}
    loss = dict(beta=args.beta, epsilon=cfg.algorithm.clip_eps_low, loss_type="grpo")
    loss.update(scale_rewards="group", num_iterations=1)
    optim = dict(optim="adamw_torch", learning_rate=args.lr, lr_scheduler_type="constant")
    optim.update(weight_decay=cfg.grpo.weight_decay, max_grad_norm=cfg.grpo.max_grad_norm)
    model = {"dtype": "float32", "attn_implementation": cfg.model.attn_implementation}
    quiet = dict(report_to="none", save_strategy="no", logging_steps=10**6, disable_tqdm=True)
    conf = GRPOConfig(
        output_dir=str(args.work_dir.resolve() / "trl"), seed=args.seed, use_cpu=True,
        max_steps=setup.steps, bf16=False, gradient_checkpointing=False,
        model_init_kwargs=model, **batch, **sampling, **loss, **optim, **quiet,
    )  # fmt: skip
    return TimedGRPOTrainer(
        model=str(setup.model_dir), reward_funcs=trl_reward(setup), args=conf,
        train_dataset=trl_dataset(setup), processing_class=processor, callbacks=[clock],
    )  # fmt: skip


class StepClock(TrainerCallback):
    """Times TRL's optimizer steps; in interleaved order runs r2dist's step k after TRL's."""

    def __init__(self):
        self.after_step = None
        self.timings = Timings()
        self.between: list[float] = []  # TRL's work outside begin..end (logging, data)
        self._start = self._resumed = 0.0
        self._phases: dict[str, float] = {}
        self._tokens = 0

    def phase(self, name: str, seconds: float, tokens: int = 0) -> None:
        self._phases[name] = self._phases.get(name, 0.0) + seconds
        self._tokens += tokens

    def on_step_begin(self, args, state, control, **kwargs):
        self._start = time.perf_counter()
        if self._resumed:
            self.between.append(self._start - self._resumed)
        self._phases, self._tokens = {}, 0

    def on_step_end(self, args, state, control, **kwargs):
        seconds = time.perf_counter() - self._start
        rollout = self._phases.get("rollout", 0.0)
        scored = self._phases.get("rollout+score", rollout)
        phases = {"rollout": rollout, "score": scored - rollout, "update": seconds - scored}
        self.timings.add(seconds, phases, self._tokens)
        print(f"TRL step {state.global_step - 1}: {seconds:.3f} s", file=sys.stderr, flush=True)
        if self.after_step is not None:
            self.after_step(state.global_step - 1)
        self._resumed = time.perf_counter()


# ----------------------------------------------------------------------------- checks


def check_same_inputs(trainer, r2dist: R2distSide, rows: int) -> tuple[int, int, int]:
    """Step 0's prompts as TRL will see them vs r2dist's encodings: the same ids and pixels.

    Returns the shortest and the longest prompt (tokens) and their image tokens."""
    from trl.data_utils import prepare_multimodal_messages

    store, proc, lengths = r2dist.workers[0].store, trainer.processing_class, []
    for i in range(rows):
        row = trainer.train_dataset[i]
        messages = prepare_multimodal_messages(row["prompt"], images=[row["image"]])
        theirs = proc.apply_chat_template(
            [messages], add_generation_prompt=True, tokenize=True, return_dict=True, return_tensors="pt"
        )  # fmt: skip
        mine = store.encode("train", [row["sample_id"]])[0]
        if theirs["input_ids"][0].tolist() != mine.input_ids or not torch.equal(
            theirs["pixel_values"], mine.pixel_values
        ):
            raise BenchError(
                f"sample {row['sample_id']}: r2dist and TRL encode its prompt differently"
            )
        lengths.append(len(mine.input_ids))
    return min(lengths), max(lengths), mine.input_ids.count(proc.image_token_id)


def check_lengths(name: str, timings: Timings, expected: int) -> None:
    bad = [n for n in timings.tokens if n != expected]
    if bad:
        raise BenchError(f"{name}: a step generated {bad[0]} tokens, not the fixed {expected}")


# ----------------------------------------------------------------------------- profile


def profile_r2dist(r2dist: R2distSide, first: int, count: int, dump: Path) -> list[str]:
    """Self time by package, the hottest functions and DeepSpeed's share; raw profile to ``dump``."""
    prof = cProfile.Profile()
    prof.enable()
    for k in range(first, first + count):
        r2dist.step(k)
    prof.disable()
    prof.dump_stats(str(dump))
    stats = pstats.Stats(prof).stats
    total = sum(row[2] for row in stats.values())
    by_package: dict[str, float] = {}
    for (path, _line, _fn), row in stats.items():
        by_package[package_of(path)] = by_package.get(package_of(path), 0.0) + row[2]
    lines = [f"r2dist under cProfile: {count} untimed steps, {total / count:.3f} s/step ({dump})"]
    lines.append("  self time by package (s/step):")
    for pkg, t in sorted(by_package.items(), key=lambda kv: -kv[1])[:6]:
        lines.append(f"  {100 * t / total:5.1f}%  {t / count:7.3f}  {pkg}")

    def listing(title: str, rows, col: int) -> None:
        lines.append(f"  {title} (s/step: self [cumulative], calls/step):")
        for (path, line, fn), row in rows:
            where = fn if path == "~" else f"{fn} ({short_path(path)}:{line})"
            lines.append(
                f"  {100 * row[col] / total:5.1f}%  {row[2] / count:7.3f} [{row[3] / count:6.3f}] "
                f"{row[1] // count:>6}  {where}"
            )

    listing("hottest by self time", sorted(stats.items(), key=lambda kv: -kv[1][2])[:10], 2)
    # ZeRO-3's own work: leave out the wrappers around the whole forward and backward.
    ds = [
        kv for kv in stats.items()
        if package_of(kv[0][0]) == "deepspeed" and kv[0][2] != "wrapped_fn"
        and not kv[0][0].endswith("engine.py")
    ]  # fmt: skip
    listing("deepspeed by cumulative time", sorted(ds, key=lambda kv: -kv[1][3])[:5], 3)
    return lines


def package_of(path: str) -> str:
    parts = Path(path).parts
    if path == "~":
        return "C built-ins (torch ops, tensor methods)"
    if "site-packages" in parts:
        return parts[parts.index("site-packages") + 1]
    return "r2dist" if "r2dist" in parts else "python stdlib / other"


def short_path(path: str) -> str:
    parts = Path(path).parts
    anchor = next((a for a in ("site-packages", "main") if a in parts), None)
    return "/".join(parts[parts.index(anchor) + 1 :]) if anchor else path


# ----------------------------------------------------------------------------- report


def med(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def header(args, cfg: Config, r2dist: R2distSide, shape: tuple[int, int, int], load) -> list[str]:
    import transformers
    import trl

    lc, tiny = cfg.learner, cfg.model.tiny
    learner = lc.backend + (f" ZeRO-{lc.zero_stage}" if lc.backend == "deepspeed" else "")
    lines = [
        f"GRPO step: r2dist (runtime=local, learner={learner}, rollout={cfg.rollout.engine}) vs "
        f"TRL {trl.__version__} GRPOTrainer; {args.order}, {args.warmup} warm-up + {args.steps} "
        "timed steps each",
        f"  torch {torch.__version__}, transformers {transformers.__version__}, python "
        f"{platform.python_version()}; {args.threads} threads on {os.cpu_count()} CPUs, load "
        f"average {load[0]:.1f} -> {load[1]:.1f}",
        f"  tiny Qwen2.5-VL (hidden {tiny.hidden_size}, {tiny.num_layers} layers); image+text "
        f"prompts of {shape[0]}-{shape[1]} tokens ({shape[2]} image); P={args.prompts} x G={args.group} x "
        f"T={args.tokens} tokens, micro-batch {args.micro_batch}, beta {args.beta}, lr {args.lr}",
    ]
    if args.override:
        lines.append(f"  r2dist overrides: {' '.join(args.override)}")
    if r2dist.patches_linear:
        lines.append(
            "  r2dist runs with DeepSpeed's process-wide F.linear replacement, TRL without"
        )
    return lines


def report(args, cfg: Config, r2dist: R2distSide, clock: StepClock, shape, load) -> dict:
    w, r2, trl = args.warmup, r2dist.timings, clock.timings
    r2_step, trl_step = med(r2.step[w:]), med(trl.step[w:])
    rp = {k: med(v[w:]) for k, v in r2.phases.items()}
    tp = {k: med(v[w:]) for k, v in trl.phases.items()}
    rows = [
        ("generation (HF generate)", rp["rollout"], tp["rollout"]),
        ("reward", rp["reward"], None),
        ("old + reference log-probs", rp["ref"], None),
        ("  reward + log-probs (TRL: both)", rp["reward"] + rp["ref"], tp["score"]),
        ("update (fwd+bwd+AdamW)", rp["update"], tp["update"]),
        ("weight sync to rollout", rp["sync"], None),
        ("whole step, median", r2_step, trl_step),
        ("whole step, min", min(r2.step[w:]), min(trl.step[w:])),
        ("whole step, max", max(r2.step[w:]), max(trl.step[w:])),
    ]
    lines = header(args, cfg, r2dist, shape, load)
    lines.append(f"  {'phase (median s)':34} {'r2dist':>8} {'TRL':>8}")
    lines += [f"  {n:34} {a:8.3f} {'-' if b is None else f'{b:.3f}':>8}" for n, a, b in rows]
    tokens = args.prompts * args.group * args.tokens
    lines.append(f"  {'completion tokens / s':34} {tokens / r2_step:8.0f} {tokens / trl_step:8.0f}")
    lines.append(
        "  (phase medians need not add up to the step's; TRL's update holds the rest of its "
        f"step; TRL outside on_step_begin..end: median {med(clock.between[max(w - 1, 0) :]):.3f} s)"
    )
    print("\n".join(lines))
    return {
        "r2dist_step_s": round(r2_step, 4),
        "trl_step_s": round(trl_step, 4),
        "ratio": round(r2_step / trl_step, 3),
        "r2dist_phases_s": {k: round(v, 4) for k, v in rp.items()},
        "trl_phases_s": {k: round(v, 4) for k, v in tp.items()},
        "r2dist_steps_s": [round(x, 3) for x in r2.step],
        "trl_steps_s": [round(x, 3) for x in trl.step],
        "warmup": w,
        "order": args.order,
        "overrides": args.override,
        "loadavg": [round(x, 2) for x in load],
    }


def run(args: argparse.Namespace, cfg: Config) -> dict:
    from transformers import PrinterCallback

    setup = prepare(args, cfg)
    clock = StepClock()
    # Built before r2dist's DeepSpeed engine makes its one-rank process group, so that
    # Accelerate sets up a plain single-process run.
    trainer = trl_trainer(args, setup, trl_processor(setup.model_dir), clock)
    trainer.remove_callback(PrinterCallback)
    r2dist = R2distSide(setup)
    shape = check_same_inputs(trainer, r2dist, args.prompts)
    load0 = os.getloadavg()[0]
    if args.order == "interleaved":
        clock.after_step = r2dist.step
    else:
        for k in range(setup.steps):
            r2dist.step(k)
    trainer.train()
    load = (load0, os.getloadavg()[0])
    check_lengths("r2dist", r2dist.timings, args.prompts * args.group * args.tokens)
    check_lengths("TRL", clock.timings, args.prompts * args.group * args.tokens)
    result = report(args, cfg, r2dist, clock, shape, load)
    if args.profile_steps:
        dump = args.work_dir / "r2dist_step.prof"
        print("\n".join(profile_r2dist(r2dist, setup.steps, args.profile_steps, dump)))
    return result


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        import trl  # noqa: F401
    except ImportError:
        print("bench_grpo: TRL is not installed: pip install -e '.[bench]'", file=sys.stderr)
        return 2
    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()
    warnings.filterwarnings("ignore", message=r".*torch\.distributed\..* is deprecated")
    torch.set_num_threads(args.threads)
    try:
        result = run(args, r2dist_config(args))
    except (RecipeError, BenchError) as exc:
        print(f"bench_grpo: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, RecipeError) else 1
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
