"""One GRPO step: r2dist's local runtime against TRL's GRPOTrainer, same work, same process.

    python tools/bench_grpo.py [--runs 3] [--steps 8] [--warmup 2] [--micro-batches 16,32,64]
                               [--override KEY=VALUE ...] [--profile-steps 2]

Held equal (the table's header repeats it):

- Model: the ``local`` recipe's tiny Qwen2.5-VL, built by ``build_tiny`` (random
  weights, a tokenizer trained on the prompts) into one HF directory. r2dist's learner,
  reference and rollout copies and TRL's policy and reference (TRL rebuilds it from
  the path when beta > 0) all load it, in float32 with the recipe's attention (``sdpa_gqa``:
  SDPA taking the grouped key/value heads itself, r2dist.models.attention).
- Inputs: image + text on both sides, through a Qwen2.5-VL processor made of the same
  tokenizer and PIL image processor (the stock one needs torchvision for its video
  half, which this stack cannot install). Before timing, the tool checks that both
  sides turn step 0's prompts into identical token ids and pixel values.
- Prompts: step k of both sides reads the P samples r2dist's ``step_ids`` picks for
  step k (TRL in that order, ``shuffle_dataset=False``); every run starts afresh, so
  r2dist's prompt cache helps only within a step.
- Work: P prompts x G samples of exactly T new tokens (min_new_tokens = max_new_tokens,
  the vision tokens suppressed; every length is checked), the same temperature and
  top_p, beta with the k3 KL, clip 0.2, the seq-mean-token-mean loss (TRL
  ``loss_type="grpo"``), group-std advantages, one iteration, AdamW at the same
  constant lr, weight decay and clipping norm, no gradient checkpointing; float32
  weights, and mixed precision on both sides or neither (r2dist's
  ``learner.mixed_precision``, the local recipe's bfloat16, is TRL's ``bf16``).
- Loss: checked once before timing: TRL's first step's completions and advantages
  are given to a fresh r2dist learner, and both must give the same loss and
  gradient norm (before clipping).
- Micro-batch: each side at its best of ``--micro-batches`` (r2dist
  ``grpo.micro_batch_size``; TRL ``per_device_train_batch_size`` with P*G/M
  accumulation steps), picked by a short untimed trial of every size.
- Reward: r2dist's own (``load_reward_fn``), wrapped in TRL's reward signature.
- Threads: ``torch.set_num_threads(--threads)`` for the whole process.

What differs is each system's own design: r2dist runs its controller ``grpo_step``
over the workers ``runtime=local`` builds (the local recipe's plain-torch learner, a
separate rollout copy re-synced after every update, the old-policy log-probs taken
from the update's own forward at one update per batch, logits at response positions
only, the HF engine's one prefill per prompt into a preallocated cache; with
``--override learner.prefix_sharing=true`` also each prompt once per group in the
reference and update passes); TRL generates with the model it trains. Left as each does it: padding (TRL
left-pads prompts and trims each micro-batch to its longest completion; r2dist
right-pads prompt + response rows) and image preprocessing (r2dist's store reads
and encodes each prompt's image once per step; TRL's collator and processor do it
in its step). ``--override learner.backend=deepspeed`` times the ZeRO-3 learner in
a world of one instead (its engine replaces ``torch.nn.functional.linear``
process-wide, so the tool restores the stock one around TRL's steps).

Timing: r2dist's whole ``grpo_step`` (rollout with the prompts' image decoding and
encoding, reward, advantages, reference log-probs, update, weight sync); TRL's step
from fetching its batch (``get_batch_samples``: its data loading, inside the timed
region as r2dist's decoding is) to ``on_step_end``. Steps alternate ABBA (TRL 0,
r2dist 0, r2dist 1, TRL 1, TRL 2, ...; never at once), so drift and load from other
jobs fall on both alike, with ``gc.collect()`` and ``gc.freeze()`` before every
step. Each of ``--runs`` runs builds both sides afresh, warms up, then times
``--steps`` pairs. The ratio is median(r2dist) / median(TRL) over all timed pairs,
with a 95 % interval from a two-level bootstrap (runs, then pairs within runs).
Peak memory: the process's peak RSS during each step (``VmHWM``, reset before the
step via ``/proc/self/clear_refs``), beside its time. ``--profile-steps`` more
r2dist steps then run under cProfile, untimed. The last line of output is a JSON
object with ``r2dist_step_s``, ``trl_step_s``, ``ratio`` and ``ratio_ci95``, also
written to ``docs/results/bench_grpo.json`` (``--result``; ``r2dist.results``: the
command, commit, date and machine beside it).
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import json
import math
import os
import platform
import pstats
import random
import shutil
import statistics
import sys
import time
import warnings
from collections.abc import Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import torch
from transformers import TrainerCallback

from r2dist import results
from r2dist.config import Config
from r2dist.data.io import Dataset, load_dataset
from r2dist.data.prompts import build_prompt_text
from r2dist.models.attention import register_sdpa_gqa
from r2dist.recipes import RecipeError, load_config
from r2dist.train.data_order import step_ids
from r2dist.train.grpo import grpo_step
from r2dist.train.prepare import prepare_model, synthetic_split

PHASES = ("rollout", "reward", "ref", "update", "sync")
STOCK_LINEAR = torch.nn.functional.linear  # taken before any DeepSpeed engine exists
BOOTSTRAP_DRAWS = 10_000


class BenchError(RuntimeError):
    """The two sides did not do the same work; the message says how."""


class Parser(argparse.ArgumentParser):
    """Usage errors as one line, named after the tool (``bench_grpo``, ``bench_sft``)."""

    def error(self, message: str):
        print(f"{Path(self.prog).stem}: {message}", file=sys.stderr)
        sys.exit(2)


@dataclass
class Setup:
    args: argparse.Namespace
    cfg: Config  # the smallest micro-batch's; data, sampling and reward are the same for all
    model_dir: Path
    train_dir: Path
    train: Dataset
    steps: int  # warm-up + timed steps of each side in a run (the profiled ones come after)


@dataclass
class Timings:
    """Per step of one side: seconds, seconds by phase, generated tokens, peak RSS (MiB)."""

    step: list[float] = field(default_factory=list)
    phases: dict[str, list[float]] = field(default_factory=dict)
    tokens: list[int] = field(default_factory=list)
    rss_mib: list[float] = field(default_factory=list)

    def add(self, seconds: float, phases: dict[str, float], tokens: int, rss: float) -> None:
        self.step.append(seconds)
        self.tokens.append(tokens)
        self.rss_mib.append(rss)
        for name, value in phases.items():
            self.phases.setdefault(name, []).append(value)

    def timed(self, warmup: int) -> Timings:
        """The same record without its first ``warmup`` steps."""
        return Timings(
            self.step[warmup:],
            {k: v[warmup:] for k, v in self.phases.items()},
            self.tokens[warmup:],
            self.rss_mib[warmup:],
        )


def bench_parser(
    tool: str, doc: str, sizes: Sequence[tuple[str, int, str]], warmup: int, micro_batches: str,
    override_example: str,
) -> Parser:
    """The options every ABBA step bench shares (runs, steps, warm-up, the micro-batch
    trial, threads, seed, profile, overrides, work dir, result file), around ``sizes``,
    the tool's own integer options; ``check_common`` checks them once parsed."""
    p = Parser(description=doc.splitlines()[0])
    for name, default, text in [
        ("runs", 3, "runs, each with both sides built afresh"),
        ("steps", 8, "timed step pairs per run"),
        ("warmup", warmup, "untimed step pairs per run before them"),
        ("trial-steps", 2, "untimed step pairs per micro-batch size when picking the best"),
        *sizes,
        ("threads", 2, "torch threads"),
        ("seed", 0, "seed of the data, the model, sampling and the bootstrap"),
        ("profile-steps", 2, "untimed r2dist steps under cProfile afterwards"),
    ]:
        p.add_argument(f"--{name}", type=int, default=default, help=text)
    p.add_argument("--micro-batches", default=micro_batches,
                   help="M candidates: rows per learner forward, each side at its best")  # fmt: skip
    p.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                   help=f"an extra r2dist config override, e.g. {override_example}")  # fmt: skip
    p.add_argument("--work-dir", type=Path, default=Path(f"outputs/{tool}"))
    p.add_argument("--result", type=Path, default=results.default_path(tool),
                   help="the result file to write (r2dist.results)")  # fmt: skip
    return p


def check_common(p: Parser, args: argparse.Namespace, positive: Sequence[str], rows: int, rows_name: str) -> None:
    """Refuse counts below their minimum (``positive``: the tool's own that must be >= 1) and
    parse ``--micro-batches``, each of which must divide the ``rows`` of a step."""
    for name in ("runs", "steps", "trial_steps", "threads", *positive):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1")
    if args.warmup < 0 or args.profile_steps < 0:
        p.error("--warmup and --profile-steps must be at least 0")
    try:
        args.micro_batches = sorted({int(m) for m in args.micro_batches.split(",")})
    except ValueError:
        p.error(f"--micro-batches must be integers separated by commas, got {args.micro_batches!r}")
    if any(m < 1 or rows % m for m in args.micro_batches):
        p.error(f"every --micro-batches size must divide {rows_name} = {rows}")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    sizes = [
        ("prompts", 8, "P: prompts per step"),
        ("group", 8, "G: samples per prompt"),
        ("tokens", 64, "T: new tokens per sample (fixed)"),
    ]
    p = bench_parser("bench_grpo", __doc__, sizes, 2, "16,32,64", "learner.backend=deepspeed")
    p.add_argument("--beta", type=float, default=0.04, help="KL coefficient")
    p.add_argument("--lr", type=float, default=1e-5, help="constant learning rate")
    args = p.parse_args(argv)
    if args.group < 2:
        p.error("--group must be at least 2")
    check_common(p, args, ("prompts", "tokens"), args.prompts * args.group, "P x G")
    return args


def run_overrides(args: argparse.Namespace, samples_per_step: int) -> dict[str, object]:
    """What every bench's r2dist run shares: the seed, its directories under ``--work-dir``,
    and enough synthetic samples for every step to have its own, also in the longest run
    (the trial's or the timed one)."""
    total = args.warmup + args.steps + args.profile_steps
    work = args.work_dir.resolve()
    return {
        "seed": args.seed,
        "output_dir": work / "r2dist",
        "data.cache_dir": work / "data",
        "data.synthetic_train": samples_per_step * max(total, args.trial_steps + 1),
    }


def r2dist_config(args: argparse.Namespace, micro_batch: int) -> Config:
    """The ``local`` recipe set to this benchmark's shape (``--override`` comes last)."""
    total = args.warmup + args.steps + args.profile_steps
    fixed = {
        **run_overrides(args, args.prompts),
        "rollout.group_size": args.group,
        "rollout.max_new_tokens": args.tokens,
        "grpo.prompts_per_step": args.prompts,
        "grpo.micro_batch_size": micro_batch,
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


def prepare(args: argparse.Namespace) -> Setup:
    """The prompts (each step its own) and a fresh tiny model that always emits T tokens."""
    from transformers import GenerationConfig

    cfg = r2dist_config(args, args.micro_batches[0])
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
    steps = args.warmup + args.steps
    return Setup(args, cfg, model_dir, train_dir, load_dataset(train_dir), steps)


@contextmanager
def linear_as(fn):
    saved, torch.nn.functional.linear = torch.nn.functional.linear, fn
    try:
        yield
    finally:
        torch.nn.functional.linear = saved


# ----------------------------------------------------------------------------- fair steps


def settle() -> None:
    """Before a timed step: collect garbage now and exempt what survives from later
    collections, so no side pays for the other's garbage inside its timing; and
    restart the peak-RSS counter."""
    gc.collect()
    gc.freeze()
    with suppress(OSError):  # not Linux, or not allowed: the peak is then the process's so far
        Path("/proc/self/clear_refs").write_text("5")


def peak_rss_mib() -> float:
    """The process's peak resident memory since ``settle`` (Linux ``VmHWM``), in MiB."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def release() -> None:
    """After a run: let the next one start from what is really alive."""
    gc.unfreeze()
    gc.collect()


class R2distSide:
    """r2dist's workers as ``runtime=local`` builds them, driven by ``grpo_step``.

    A ZeRO-3 DeepSpeed engine replaces ``torch.nn.functional.linear`` process-wide with
    its own autograd function (so every nn.Linear, the rollout and reference copies
    too, goes through it). r2dist's steps run with that replacement, as in a real local
    run; between them it is undone, so that TRL runs on stock PyTorch.
    """

    def __init__(self, setup: Setup, micro_batch: int):
        from r2dist.runtime.local import LocalRuntime

        cfg = r2dist_config(setup.args, micro_batch)
        runtime = LocalRuntime(cfg, {"train": setup.train_dir})
        learner = runtime.learner("grpo", setup.model_dir, setup.model_dir)
        self.workers = (runtime.rollout(setup.model_dir), runtime.reward(), learner)
        self.ctx = SimpleNamespace(cfg=cfg, train=setup.train)  # all grpo_step reads
        self.timings = Timings()
        self.linear = torch.nn.functional.linear
        self.patches_linear = self.linear is not STOCK_LINEAR
        torch.nn.functional.linear = STOCK_LINEAR

    @property
    def learner(self):
        return self.workers[2]

    def step(self, k: int, quiet: bool = False) -> None:
        settle()
        with linear_as(self.linear):
            start = time.perf_counter()
            metrics, scored = grpo_step(self.ctx, self.workers, k)
            seconds = time.perf_counter() - start
        phases = {p: metrics[f"timing_s/{p}"] for p in PHASES}
        tokens = sum(len(g.token_ids) for _, g, _ in scored)
        self.timings.add(seconds, phases, tokens, peak_rss_mib())
        if not quiet:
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


def trl_dataset(setup: Setup, steps: int):
    """Rows in r2dist's step order: step k reads rows [k*P, (k+1)*P)."""
    from datasets import Dataset as HFDataset
    from PIL import Image

    cfg, d, by_id = setup.cfg, setup.cfg.data, setup.train.by_id()
    ids = [s.id for s in setup.train.samples]
    rows = []
    for k in range(steps):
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


def trl_trainer(setup: Setup, processor, clock: StepClock, micro_batch: int, steps: int):
    from trl import GRPOConfig, GRPOTrainer

    from r2dist.models.loading import load_processor

    class TimedGRPOTrainer(GRPOTrainer):
        """Tells ``clock`` its data loading's time, the rollout's and the rollout+scoring's
        (reward, reference); the step's batch, loss and gradient norm for the loss check."""

        def get_batch_samples(self, *args, **kwargs):
            start = time.perf_counter()
            out = super().get_batch_samples(*args, **kwargs)
            clock.data_s = time.perf_counter() - start
            return out

        def compute_loss(self, *args, **kwargs):
            loss = super().compute_loss(*args, **kwargs)  # already / accumulation steps
            clock.loss += float(loss.detach())
            return loss

        def _clip_grad_norm(self, *args, **kwargs):
            clock.grad_norm = float(super()._clip_grad_norm(*args, **kwargs))  # before clipping
            return clock.grad_norm

        def _generate(self, prompts):
            start = time.perf_counter()
            out = super()._generate(prompts)
            clock.phase("rollout", time.perf_counter() - start, sum(len(c) for c in out[1]))
            return out

        def _generate_and_score_completions(self, inputs):
            start = time.perf_counter()
            out = super()._generate_and_score_completions(inputs)
            clock.phase("rollout+score", time.perf_counter() - start)
            if clock.advantages is not None:  # the loss check's own, never zero
                out["advantages"] = clock.advantages.to(out["advantages"])
            clock.batch = ([row["sample_id"] for row in inputs], out)
            return out

    args, cfg = setup.args, setup.cfg
    P, G, T, M = args.prompts, args.group, args.tokens, micro_batch
    banned = load_processor(setup.model_dir, cfg.model).banned_token_ids
    batch = dict(per_device_train_batch_size=M, gradient_accumulation_steps=P * G // M)
    sampling = dict(num_generations=G, max_completion_length=T, top_k=0, top_p=cfg.rollout.top_p)
    sampling.update(temperature=cfg.rollout.temperature, shuffle_dataset=False)
    sampling["generation_kwargs"] = {"min_new_tokens": T, "suppress_tokens": banned}
    loss = dict(beta=args.beta, epsilon=cfg.algorithm.clip_eps_low, loss_type="grpo")
    loss.update(scale_rewards="group", num_iterations=1)
    optim = dict(optim="adamw_torch", learning_rate=args.lr, lr_scheduler_type="constant")
    optim.update(weight_decay=cfg.grpo.weight_decay, max_grad_norm=cfg.grpo.max_grad_norm)
    # The same attention as r2dist's side (the local recipe's sdpa_gqa, registered with HF).
    register_sdpa_gqa()
    model = {"dtype": "float32", "attn_implementation": cfg.model.attn_implementation}
    quiet = dict(report_to="none", save_strategy="no", logging_steps=10**6, disable_tqdm=True)
    conf = GRPOConfig(
        output_dir=str(args.work_dir.resolve() / "trl"), seed=args.seed, use_cpu=True,
        max_steps=steps, bf16=cfg.learner.mixed_precision == "bfloat16",
        gradient_checkpointing=False,
        model_init_kwargs=model, **batch, **sampling, **loss, **optim, **quiet,
    )  # fmt: skip
    return TimedGRPOTrainer(
        model=str(setup.model_dir), reward_funcs=trl_reward(setup), args=conf,
        train_dataset=trl_dataset(setup, steps), processing_class=processor, callbacks=[clock],
    )  # fmt: skip


class StepClock(TrainerCallback):
    """Times TRL's optimizer steps and runs r2dist's between them in ABBA order.

    After TRL's even step k: r2dist's step k, then r2dist's step k + 1, so that TRL's
    step k + 1 comes after it: TRL 0, r2dist 0, r2dist 1, TRL 1, TRL 2, r2dist 2, ...
    """

    def __init__(self, r2dist: R2distSide | None = None, quiet: bool = False):
        self.r2dist, self.quiet = r2dist, quiet
        self.timings = Timings()
        self.data_s = 0.0  # the coming step's get_batch_samples
        self.loss, self.grad_norm = 0.0, math.nan
        self.batch: tuple[list[str], dict] | None = None
        self.advantages: torch.Tensor | None = None
        self._start = 0.0
        self._phases: dict[str, float] = {}
        self._tokens = 0

    def phase(self, name: str, seconds: float, tokens: int = 0) -> None:
        self._phases[name] = self._phases.get(name, 0.0) + seconds
        self._tokens += tokens

    def on_train_begin(self, args, state, control, **kwargs):
        settle()  # before step 0's data loading

    def on_step_begin(self, args, state, control, **kwargs):
        self._start = time.perf_counter()
        self._phases, self._tokens, self.loss = {}, 0, 0.0

    def on_step_end(self, args, state, control, **kwargs):
        seconds = self.data_s + time.perf_counter() - self._start
        rss = peak_rss_mib()
        k = state.global_step - 1
        rollout = self._phases.get("rollout", 0.0)
        scored = self._phases.get("rollout+score", rollout)
        phases = {"data": self.data_s, "rollout": rollout, "score": scored - rollout}
        phases["update"] = seconds - self.data_s - scored
        self.timings.add(seconds, phases, self._tokens, rss)
        if not self.quiet:
            print(f"TRL step {k}: {seconds:.3f} s", file=sys.stderr, flush=True)
        if self.r2dist is not None and k % 2 == 0:
            self.r2dist.step(k, self.quiet)
            if k + 1 < state.max_steps:
                self.r2dist.step(k + 1, self.quiet)
        settle()  # before the next step's data loading


# ----------------------------------------------------------------------------- one run


def paired_run(setup: Setup, processor, micro: dict[str, int], steps: int, quiet: bool = False):
    """Both sides built afresh at their micro-batch sizes, ``steps`` ABBA pairs.

    Returns (r2dist side, TRL clock); the sides' lengths are checked."""
    from transformers import PrinterCallback

    clock = StepClock(quiet=quiet)
    # Built before r2dist's DeepSpeed engine (if any) makes its one-rank process group,
    # so that Accelerate sets up a plain single-process run.
    trainer = trl_trainer(setup, processor, clock, micro["trl"], steps)
    trainer.remove_callback(PrinterCallback)
    clock.r2dist = R2distSide(setup, micro["r2dist"])
    trainer.train()
    expected = setup.args.prompts * setup.args.group * setup.args.tokens
    check_lengths("r2dist", clock.r2dist.timings, expected)
    check_lengths("TRL", clock.timings, expected)
    return clock.r2dist, clock, trainer


def pick_micro_batches(setup, processor, paired=paired_run) -> tuple[dict[str, int], list[str]]:
    """Each side's fastest micro-batch size over a short run of every candidate (the
    first pair of each run is its warm-up and not counted). ``paired`` is the bench's
    ``paired_run`` (tools/bench_sft.py passes its own); ``setup.args`` has
    ``micro_batches`` and ``trial_steps``."""
    args = setup.args
    trials: dict[str, dict[int, float]] = {"r2dist": {}, "trl": {}}
    for m in args.micro_batches:
        r2dist, clock, trainer = paired(
            setup, processor, {"r2dist": m, "trl": m}, 1 + args.trial_steps, quiet=True
        )
        trials["r2dist"][m] = med(r2dist.timings.step[1:])
        trials["trl"][m] = med(clock.timings.step[1:])
        del r2dist, clock, trainer
        release()
    best = {side: min(t, key=t.get) for side, t in trials.items()}
    lines = [f"  micro-batch trial (median s over {args.trial_steps} untimed pairs):"]
    for m in args.micro_batches:
        lines.append(
            f"    M={m:<3} r2dist {trials['r2dist'][m]:7.3f}{' *' if best['r2dist'] == m else '  '}"
            f"   TRL {trials['trl'][m]:7.3f}{' *' if best['trl'] == m else ''}"
        )
    return best, lines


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


def check_same_loss(setup: Setup, processor) -> tuple[dict[str, float], tuple[int, int, int]]:
    """TRL's step 0 against a fresh r2dist learner on TRL's completions: the same loss and
    gradient norm (before clipping). Also checks the inputs first.

    A random model's completions all score alike, which makes every advantage 0, so
    both sides are given the same seeded random advantages instead. At step 0 the
    policy is the reference (KL 0) and the ratio is 1, so the loss is minus the mean
    advantage; the gradient norm is the telling figure."""
    from transformers import PrinterCallback

    from r2dist.workers.learner import GRPOBatch

    micro = setup.args.micro_batches[0]
    clock = StepClock(quiet=True)
    rows = setup.args.prompts * setup.args.group
    clock.advantages = torch.randn(rows, generator=torch.Generator().manual_seed(setup.args.seed))
    trainer = trl_trainer(setup, processor, clock, micro, 1)
    trainer.remove_callback(PrinterCallback)
    side = R2distSide(setup, micro)
    shape = check_same_inputs(trainer, side, setup.args.prompts)
    trainer.train()
    ids, out = clock.batch
    mask = out["completion_mask"].bool()
    responses = [row[keep].tolist() for row, keep in zip(out["completion_ids"], mask, strict=True)]
    batch = GRPOBatch("train", ids, responses)
    with linear_as(side.linear):
        ref = side.learner.logprobs(batch, reference=True)
        stats = side.learner.grpo_update(batch, None, ref, clock.advantages)
    check = {
        "r2dist_loss": stats.loss,
        "trl_loss": clock.loss,
        "r2dist_grad_norm": stats.grad_norm,
        "trl_grad_norm": clock.grad_norm,
    }
    loss_tol, norm_tol = check_tolerances(side.ctx.cfg, 1e-4, 1e-3)
    same_loss = abs(check["r2dist_loss"] - check["trl_loss"]) <= 1e-6 + loss_tol * abs(clock.loss)
    same_norm = math.isclose(check["r2dist_grad_norm"], check["trl_grad_norm"], rel_tol=norm_tol)
    if not (same_loss and same_norm):
        raise BenchError(f"r2dist and TRL differ on the same completions: {check}")
    return check, shape


def check_tolerances(cfg: Config, loss: float, grad_norm: float) -> tuple[float, float]:
    """The relative tolerances of a bench's same-work check: ``loss`` and ``grad_norm`` in
    float32; under bfloat16 autocast r2dist's LM head runs in float32 and TRL's in
    bfloat16 (r2dist.workers.precision), so the two agree to bfloat16's rounding only."""
    return (1e-3, 1e-2) if cfg.learner.mixed_precision == "bfloat16" else (loss, grad_norm)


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


def bootstrap_ratio(runs: list[tuple[list[float], list[float]]], seed: int) -> tuple[float, float]:
    """95 % interval of median(r2dist) / median(TRL): runs resampled, then the step
    pairs within each drawn run (pairs stay pairs: both sides saw the same load)."""
    rng = random.Random(seed)
    draws = []
    for _ in range(BOOTSTRAP_DRAWS):
        mine, theirs = [], []
        for _ in runs:
            r2, trl = runs[rng.randrange(len(runs))]
            for i in (rng.randrange(len(r2)) for _ in r2):
                mine.append(r2[i])
                theirs.append(trl[i])
        draws.append(med(mine) / med(theirs))
    draws.sort()
    return draws[int(0.025 * BOOTSTRAP_DRAWS)], draws[int(0.975 * BOOTSTRAP_DRAWS) - 1]


def header(args, cfg: Config, side: R2distSide, best, shape, load) -> list[str]:
    import transformers
    import trl

    lc, tiny = cfg.learner, cfg.model.tiny
    learner = lc.backend + (f" ZeRO-{lc.zero_stage}" if lc.backend == "deepspeed" else "")
    lines = [
        f"GRPO step: r2dist (runtime=local, learner={learner}, rollout={cfg.rollout.engine}) vs "
        f"TRL {trl.__version__} GRPOTrainer; ABBA, {args.runs} runs x ({args.warmup} warm-up + "
        f"{args.steps} timed) step pairs",
        f"  torch {torch.__version__}, transformers {transformers.__version__}, python "
        f"{platform.python_version()}; {args.threads} threads on {os.cpu_count()} CPUs, load "
        f"average {load[0]:.1f} -> {load[1]:.1f}",
        f"  tiny Qwen2.5-VL (hidden {tiny.hidden_size}, {tiny.num_layers} layers); image+text "
        f"prompts of {shape[0]}-{shape[1]} tokens ({shape[2]} image); P={args.prompts} x "
        f"G={args.group} x T={args.tokens} tokens, micro-batch r2dist {best['r2dist']} / TRL "
        f"{best['trl']} (best of {args.micro_batches}), beta {args.beta}, lr {args.lr}",
    ]
    if args.override:
        lines.append(f"  r2dist overrides: {' '.join(args.override)}")
    if side.patches_linear:
        lines.append(
            "  r2dist runs with DeepSpeed's process-wide F.linear replacement, TRL without"
        )
    return lines


def pooled(parts: list[Timings]) -> Timings:
    out = Timings()
    for t in parts:
        for i, seconds in enumerate(t.step):
            phases = {k: v[i] for k, v in t.phases.items()}
            out.add(seconds, phases, t.tokens[i], t.rss_mib[i])
    return out


def report(args, side: R2distSide, runs, best, shape, load, check, trial_lines) -> dict:
    r2, trl = pooled([a for a, _ in runs]), pooled([b for _, b in runs])
    r2_step, trl_step = med(r2.step), med(trl.step)
    low, high = bootstrap_ratio([(a.step, b.step) for a, b in runs], args.seed)
    rp = {k: med(v) for k, v in r2.phases.items()}
    tp = {k: med(v) for k, v in trl.phases.items()}
    rows = [
        ("data loading (TRL; r2dist: in rollout)", None, tp["data"]),
        ("generation (HF generate)", rp["rollout"], tp["rollout"]),
        ("reward", rp["reward"], None),
        ("reference log-probs", rp["ref"], None),
        ("  reward + log-probs (TRL: both)", rp["reward"] + rp["ref"], tp["score"]),
        ("update (fwd+bwd+AdamW)", rp["update"], tp["update"]),
        ("weight sync to rollout", rp["sync"], None),
        ("whole step, median", r2_step, trl_step),
        ("whole step, min", min(r2.step), min(trl.step)),
        ("whole step, max", max(r2.step), max(trl.step)),
        ("peak RSS in a step, median (MiB)", med(r2.rss_mib), med(trl.rss_mib)),
    ]
    lines = header(args, side.ctx.cfg, side, best, shape, load) + trial_lines
    lines.append(
        f"  loss check on TRL's step-0 completions: loss r2dist {check['r2dist_loss']:.3e} / TRL "
        f"{check['trl_loss']:.3e}, grad norm r2dist {check['r2dist_grad_norm']:.6f} / TRL "
        f"{check['trl_grad_norm']:.6f}"
    )
    lines.append(f"  {'phase (median s over all timed steps)':40} {'r2dist':>8} {'TRL':>8}")
    lines += [
        f"  {n:40} {'-' if a is None else f'{a:.3f}':>8} {'-' if b is None else f'{b:.3f}':>8}"
        for n, a, b in rows
    ]
    tokens = args.prompts * args.group * args.tokens
    lines.append(f"  {'completion tokens / s':40} {tokens / r2_step:8.0f} {tokens / trl_step:8.0f}")
    per_run = ", ".join(f"{med(a.step) / med(b.step):.3f}" for a, b in runs)
    lines.append(
        f"  ratio r2dist / TRL = {r2_step / trl_step:.3f}, 95 % interval [{low:.3f}, {high:.3f}] "
        f"over {len(r2.step)} pairs in {len(runs)} runs (per run: {per_run})"
    )
    if len(r2.step) < 20 or len(runs) < 3:
        lines.append("  (fewer than 20 pairs or 3 runs: the interval is indicative only)")
    lines.append(
        "  (phase medians need not add up to the step's; TRL's update holds the rest of its step)"
    )
    print("\n".join(lines))
    return {
        "r2dist_step_s": round(r2_step, 4),
        "trl_step_s": round(trl_step, 4),
        "ratio": round(r2_step / trl_step, 3),
        "ratio_ci95": [round(low, 3), round(high, 3)],
        "pairs": len(r2.step),
        "runs": len(runs),
        "micro_batch": best,
        "r2dist_phases_s": {k: round(v, 4) for k, v in rp.items()},
        "trl_phases_s": {k: round(v, 4) for k, v in tp.items()},
        "r2dist_peak_rss_mib": round(med(r2.rss_mib), 1),
        "trl_peak_rss_mib": round(med(trl.rss_mib), 1),
        "r2dist_steps_s": [[round(x, 3) for x in a.step] for a, _ in runs],
        "trl_steps_s": [[round(x, 3) for x in b.step] for _, b in runs],
        "loss_check": {k: float(f"{v:.6g}") for k, v in check.items()},
        "overrides": args.override,
        "loadavg": [round(x, 2) for x in load],
    }


def run(args: argparse.Namespace) -> dict:
    setup = prepare(args)
    processor = trl_processor(setup.model_dir)
    check, shape = check_same_loss(setup, processor)
    release()
    best, trial_lines = pick_micro_batches(setup, processor)
    load0 = os.getloadavg()[0]
    runs = []
    for i in range(args.runs):
        side, clock, trainer = paired_run(setup, processor, best, setup.steps)
        runs.append((side.timings.timed(args.warmup), clock.timings.timed(args.warmup)))
        if i + 1 < args.runs:  # the last run's r2dist side stays for the profile
            del side, clock, trainer
            release()
    load = (load0, os.getloadavg()[0])
    result = report(args, side, runs, best, shape, load, check, trial_lines)
    if args.profile_steps:
        dump = args.work_dir / "r2dist_step.prof"
        print("\n".join(profile_r2dist(side, setup.steps, args.profile_steps, dump)))
    return result


def main(argv: list[str] | None = None) -> int:
    return run_bench("bench_grpo", parse_args(argv), run)


def run_bench(name: str, args: argparse.Namespace, run) -> int:
    """A TRL bench's main once its arguments are parsed: ``run(args)``'s result as the
    last line of output and into ``args.result``; exit 2 without TRL or on a bad
    recipe, 1 when the two sides did not do the same work."""
    try:
        import trl  # noqa: F401
    except ImportError:
        print(f"{name}: TRL is not installed: pip install -e '.[bench]'", file=sys.stderr)
        return 2
    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()
    warnings.filterwarnings("ignore", message=r".*torch\.distributed\..* is deprecated")
    torch.set_num_threads(args.threads)
    try:
        result = run(args)
    except (RecipeError, BenchError) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, RecipeError) else 1
    print(json.dumps(result))
    results.write(args.result, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
