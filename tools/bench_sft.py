"""One SFT step: r2dist's learner against TRL's SFTTrainer, same work, same process.

    python tools/bench_sft.py [--runs 3] [--steps 8] [--warmup 1] [--batch 16]
                              [--micro-batches 4,8,16] [--override KEY=VALUE ...]
                              [--profile-steps 2] [--baseline KEY=VALUE ...]

The SFT counterpart of tools/bench_grpo.py, whose helpers it imports (fair steps,
peak RSS, the bootstrap, the Qwen2.5-VL processor, the profile, the micro-batch trial).

Held equal (the header repeats it):

- Model: the ``local`` recipe's tiny Qwen2.5-VL, built by ``build_tiny`` into one HF
  directory that both sides load, float32, the recipe's attention (``sdpa_gqa``),
  every weight trained (``model.freeze_vision`` off), no gradient checkpointing; mixed
  precision on both sides or neither (r2dist's ``learner.mixed_precision``, the local
  recipe's bfloat16: torch.autocast over float32 weights, which TRL's ``bf16`` is too).
- Samples: step k of both sides is the B samples r2dist's ``step_ids`` picks for SFT
  step k, in that order (TRL's dataset holds them step by step and is read with
  ``train_sampling_strategy="sequential"``); every run starts afresh.
- Sequences: the same prompt (chat template, image) and the same response tokens,
  closed by ``<|im_end|>``. TRL gets them as a standard prompt-completion dataset
  (the rendered prompt string, the response string, the image): its conversational
  form would append the template's newline after ``<|im_end|>``, one more trained
  token a row than r2dist's. Before timing, the tool checks every row of TRL's
  step-0 micro-batches against r2dist's encodings: the same token ids, the loss at
  exactly the response's positions, the same pixel values and image grids.
- Loss: response tokens only, one mean over the whole batch (r2dist's ``sft_loss``
  with the batch's token count; TRL ``completion_only_loss=True``, its loss over
  ``num_items_in_batch``, which transformers counts for this model only when told
  to: ``batch_token_mean``; left alone, TRL averages micro-batch means). Checked before timing: step 0 of both sides from the same
  weights on the same batch must give the same loss and gradient norm (before clipping).
- Optimizer: AdamW at the same constant lr, weight decay and clipping norm.
- Micro-batch: each side at its best of ``--micro-batches`` (r2dist
  ``sft.micro_batch_size``; TRL ``per_device_train_batch_size`` with B/M accumulation
  steps), picked by a short untimed trial of every size.
- Threads: ``torch.set_num_threads(--threads)`` for the whole process.

TRL 1.20's best setting for this model: padded micro-batches. Its ``SFTTrainer``
refuses both ``packing=True`` ("Packing is not supported for vision datasets") and
``padding_free=True`` ("Padding-free training is yet not supported for vision
datasets") once the dataset has images; its vision collator left-pads the prompts,
right-pads the completions and flushes every row left, so a micro-batch is padded to
its longest row. Its length-grouped samplers (transformers' ``group_by_length``)
would reorder the samples across steps, so that the two sides no longer train on the
same batches; they are left off. ``completion_only_loss`` it supports, and uses.
What differs is each system's own design: TRL's collator reads and encodes the images
in its data loading (timed, as r2dist's encoding inside ``sft_step`` is), its fused
LM head and its entropy and token-accuracy metrics; r2dist's logits at the response
positions only and its own micro-batch plan (``--override sft.micro_batch_tokens=N``
packs rows by length instead).

Timing: r2dist's whole ``Learner.sft_step`` (prompt encoding with the images,
forward, backward, AdamW); TRL's step from fetching its batch (``get_batch_samples``)
to ``on_step_end``. Steps alternate ABBA (TRL 0, r2dist 0, r2dist 1, TRL 1, ...) with
``gc.collect()`` and ``gc.freeze()`` before each; ``--runs`` runs, each built afresh,
``--warmup`` untimed then ``--steps`` timed pairs. Reported: the median step, the
response and the total (prompt + image + response, padding excluded) tokens per
second (median over steps), peak RSS in a step (``VmHWM``; both models live in the
one process), and median(r2dist) / median(TRL) with a 95 % two-level bootstrap
interval. ``--baseline KEY=VALUE`` adds a third side, r2dist with those overrides on top (what
it ran before a change: ``learner.mixed_precision=none`` is the float32 step this
release replaced), at its own best micro-batch, stepped inside the same ABBA (r2dist
k, baseline k and k + 1, r2dist k + 1); reported as the speed-up baseline / r2dist
with the same bootstrap. ``--profile-steps`` more r2dist steps then run under
cProfile, untimed.
The last line of output is a JSON object, also written to
``docs/results/bench_sft.json`` (``--result``; ``r2dist.results``).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from bench_grpo import (
    STOCK_LINEAR,
    BenchError,
    Timings,
    bench_parser,
    bootstrap_ratio,
    check_common,
    check_tolerances,
    linear_as,
    med,
    peak_rss_mib,
    pick_micro_batches,
    pooled,
    profile_r2dist,
    release,
    run_bench,
    run_overrides,
    settle,
    trl_processor,
)
from transformers import TrainerCallback

from r2dist.config import Config
from r2dist.data.io import Dataset, load_dataset
from r2dist.data.prompts import build_messages, sft_response
from r2dist.models.attention import register_sdpa_gqa
from r2dist.models.processor import EncodedPrompt
from r2dist.recipes import load_config
from r2dist.train.data_order import step_ids
from r2dist.train.prepare import prepare_model, synthetic_split

IGNORE = -100  # TRL's label at positions without loss


@dataclass
class Setup:
    args: argparse.Namespace
    cfg: Config  # the smallest micro-batch's; data and optimizer are the same for all
    model_dir: Path
    train_dir: Path
    train: Dataset
    steps: int  # warm-up + timed steps of each side in a run (the profiled ones come after)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    sizes = [("batch", 16, "B: samples per optimizer step (the local recipe's sft.batch_size)")]
    p = bench_parser("bench_sft", __doc__, sizes, 1, "4,8,16", "sft.micro_batch_tokens=4096")
    p.add_argument("--lr", type=float, default=2e-3, help="constant learning rate")
    p.add_argument("--baseline", action="append", default=[], metavar="KEY=VALUE",
                   help="time a second r2dist side too, with these overrides on top (what r2dist "
                   "ran before a change, e.g. learner.mixed_precision=none); repeatable")  # fmt: skip
    args = p.parse_args(argv)
    check_common(p, args, ("batch",), args.batch, "--batch")
    return args


def r2dist_config(args: argparse.Namespace, micro_batch: int, baseline: bool = False) -> Config:
    """The ``local`` recipe set to this benchmark's shape (``--override`` comes last, then
    ``--baseline`` for the baseline side)."""
    total = args.warmup + args.steps + args.profile_steps
    fixed = {
        **run_overrides(args, args.batch),
        "sft.batch_size": args.batch,
        "sft.micro_batch_size": micro_batch,
        "sft.lr": args.lr,
        "sft.schedule": "constant",
        "sft.warmup_steps": 0,
        "sft.steps": total,
        "model.dtype": "float32",
        "model.gradient_checkpointing": "false",
        "model.freeze_vision": "false",
    }
    extra = [*args.override, *(args.baseline if baseline else [])]
    return load_config("local", [*(f"{k}={v}" for k, v in fixed.items()), *extra])


def prepare(args: argparse.Namespace) -> Setup:
    """The samples (each step its own) and a fresh tiny model."""
    cfg = r2dist_config(args, args.micro_batches[0])
    d = cfg.data
    train_dir = synthetic_split(
        Path(d.cache_dir), d.synthetic_train, d.synthetic_seed, d.image_size
    )
    out = Path(cfg.output_dir)
    model_dir = Path(prepare_model(cfg, {"train": train_dir}, out))
    steps = args.warmup + args.steps
    return Setup(args, cfg, model_dir, train_dir, load_dataset(train_dir), steps)


def step_samples(setup: Setup, k: int) -> list[str]:
    ids = [s.id for s in setup.train.samples]
    return step_ids(ids, setup.args.batch, setup.cfg.seed, "sft", k)


# ----------------------------------------------------------------------------- r2dist


class R2distSide:
    """r2dist's SFT learner as ``runtime=local`` builds it, one ``sft_step`` a step.

    As in tools/bench_grpo.py, a DeepSpeed engine's process-wide ``F.linear``
    replacement (``learner.backend=deepspeed``) is active in r2dist's steps only."""

    def __init__(self, setup: Setup, micro_batch: int, baseline: bool = False):
        from r2dist.runtime.local import LocalRuntime

        cfg = r2dist_config(setup.args, micro_batch, baseline)
        self.setup, self.cfg, self.name = setup, cfg, "baseline" if baseline else "r2dist"
        self.learner = LocalRuntime(cfg, {"train": setup.train_dir}).learner("sft", setup.model_dir)
        self.timings = Timings()
        self.first_loss, self.first_grad_norm = math.nan, math.nan
        self.linear = torch.nn.functional.linear
        self.patches_linear = self.linear is not STOCK_LINEAR
        torch.nn.functional.linear = STOCK_LINEAR

    def step(self, k: int, quiet: bool = False) -> None:
        ids = step_samples(self.setup, k)
        settle()
        with linear_as(self.linear):
            start = time.perf_counter()
            stats = self.learner.sft_step("train", ids)
            seconds = time.perf_counter() - start
        self.timings.add(seconds, {}, stats.tokens, peak_rss_mib())
        if k == 0:
            self.first_loss, self.first_grad_norm = stats.loss, stats.grad_norm
        if not quiet:
            print(f"{self.name} step {k}: {seconds:.3f} s", file=sys.stderr, flush=True)

    def encoded(self, k: int) -> tuple[list[EncodedPrompt], list[list[int]]]:
        """Step k's prompts and responses as r2dist's learner builds them."""
        store, ids = self.learner.store, step_samples(self.setup, k)
        return store.encode("train", ids), store.sft_target_ids("train", ids)


# ----------------------------------------------------------------------------- TRL


def trl_dataset(setup: Setup, processor, steps: int):
    """Standard prompt-completion rows in r2dist's step order: step k reads rows
    [k*B, (k+1)*B). The prompt is the chat template's text with one image placeholder
    (the processor expands it), the completion the SFT target closed by the end token."""
    from datasets import Dataset as HFDataset
    from PIL import Image

    d, by_id, tok = setup.cfg.data, setup.train.by_id(), processor.tokenizer
    end = tok.convert_ids_to_tokens(tok.convert_tokens_to_ids("<|im_end|>"))
    rows = []
    for k in range(steps):
        for sid in step_samples(setup, k):
            s = by_id[sid]
            with Image.open(setup.train.root / s.image) as im:
                image = im.convert("RGB")
            messages = build_messages(s, d.prompt_style, d.decimals, d.scene_hints)
            prompt = processor.apply_chat_template(
                messages, tokenize=False, add_generation_prompt=True
            )
            rows.append(
                {
                    "prompt": prompt,
                    "completion": sft_response(s, d.cot_style, d.decimals) + end,
                    "image": image,
                }
            )
    return HFDataset.from_list(rows)


@dataclass
class BatchTokens:
    """One TRL step's micro-batches, counted: response (trained), real and padded tokens."""

    response: int
    total: int
    padded: int

    @classmethod
    def of(cls, micro_batches: Sequence[dict]) -> BatchTokens:
        return cls(
            sum(int((b["labels"] != IGNORE).sum()) for b in micro_batches),
            sum(int(b["attention_mask"].sum()) for b in micro_batches),
            sum(b["input_ids"].numel() for b in micro_batches),
        )


@dataclass
class StepClock(TrainerCallback):
    """Times TRL's optimizer steps and runs r2dist's between them in ABBA order
    (as tools/bench_grpo.py's clock: after TRL's even step k, r2dist's k and k + 1;
    with a baseline side, r2dist k, baseline k and k + 1, r2dist k + 1)."""

    r2dist: R2distSide | None = None
    baseline: R2distSide | None = None
    quiet: bool = False
    keep_first: bool = False  # keep step 0's micro-batches for the input check
    timings: Timings = field(default_factory=Timings)
    counts: list[BatchTokens] = field(default_factory=list)
    first_batches: list[dict] = field(default_factory=list)
    first_loss: float = math.nan
    first_grad_norm: float = math.nan
    data_s: float = 0.0  # the coming step's get_batch_samples
    loss: float = 0.0
    grad_norm: float = math.nan
    _start: float = 0.0
    _count: BatchTokens | None = None

    def fetched(self, seconds: float, micro_batches: list[dict]) -> None:
        self.data_s, self._count = seconds, BatchTokens.of(micro_batches)
        if self.keep_first and not self.counts:
            self.first_batches = micro_batches

    def on_train_begin(self, args, state, control, **kwargs):
        settle()  # before step 0's data loading

    def on_step_begin(self, args, state, control, **kwargs):
        self._start, self.loss = time.perf_counter(), 0.0

    def on_step_end(self, args, state, control, **kwargs):
        seconds = self.data_s + time.perf_counter() - self._start
        rss = peak_rss_mib()
        k = state.global_step - 1
        self.timings.add(seconds, {"data": self.data_s}, self._count.response, rss)
        self.counts.append(self._count)
        if k == 0:
            self.first_loss, self.first_grad_norm = self.loss, self.grad_norm
        if not self.quiet:
            print(f"TRL step {k}: {seconds:.3f} s", file=sys.stderr, flush=True)
        if self.r2dist is not None and k % 2 == 0:
            sides = [self.r2dist, *([self.baseline] if self.baseline else [])]
            for side in sides:
                side.step(k, self.quiet)
            if k + 1 < state.max_steps:
                for side in reversed(sides):
                    side.step(k + 1, self.quiet)
        settle()  # before the next step's data loading


def batch_token_mean(trainer) -> None:
    """Make TRL's SFT loss one mean over the whole step's response tokens, as r2dist's.

    Qwen2.5-VL does not declare ``accepts_loss_kwargs``, so transformers 5 passes no
    ``num_items_in_batch`` to ``compute_loss``: TRL then divides each micro-batch's
    loss by its own token count and the sum by the accumulation steps, a mean of
    micro-batch means that equals r2dist's only at one micro-batch a step. Declaring
    the model's loss as taking the count makes transformers count the batch's
    trained labels once a step and TRL divide by that (its loss then counts as
    scaled for accumulation): the same forwards, a different weighting only.
    """
    trainer.model_accepts_loss_kwargs = True


def trl_trainer(setup: Setup, processor, clock: StepClock, micro_batch: int, steps: int):
    from transformers import PrinterCallback
    from trl import SFTConfig, SFTTrainer

    class TimedSFTTrainer(SFTTrainer):
        """Tells ``clock`` its data loading's time and batches, the step's loss and
        gradient norm (before clipping). Its loss is r2dist's, the mean over the whole
        batch's response tokens (see ``batch_token_mean``)."""

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            batch_token_mean(self)

        def get_batch_samples(self, *args, **kwargs):
            start = time.perf_counter()
            out = super().get_batch_samples(*args, **kwargs)
            clock.fetched(time.perf_counter() - start, out[0])
            return out

        def compute_loss(self, *args, **kwargs):
            loss = super().compute_loss(*args, **kwargs)  # over the whole batch's tokens
            clock.loss += float(loss.detach())
            return loss

        def _clip_grad_norm(self, *args, **kwargs):
            clock.grad_norm = float(super()._clip_grad_norm(*args, **kwargs))
            return clock.grad_norm

    args, s = setup.args, setup.cfg.sft
    batch = dict(
        per_device_train_batch_size=micro_batch,
        gradient_accumulation_steps=args.batch // micro_batch,
    )
    data = dict(completion_only_loss=True, packing=False, padding_free=False, max_length=None)
    data.update(train_sampling_strategy="sequential", shuffle_dataset=False)
    optim = dict(optim="adamw_torch", learning_rate=args.lr, lr_scheduler_type="constant")
    optim.update(weight_decay=s.weight_decay, max_grad_norm=s.max_grad_norm)
    register_sdpa_gqa()  # the same attention as r2dist's side
    model = {"dtype": "float32", "attn_implementation": setup.cfg.model.attn_implementation}
    quiet = dict(report_to="none", save_strategy="no", logging_steps=10**6, disable_tqdm=True)
    conf = SFTConfig(
        output_dir=str(args.work_dir.resolve() / "trl"), seed=args.seed, use_cpu=True,
        max_steps=steps, bf16=setup.cfg.learner.mixed_precision == "bfloat16",
        gradient_checkpointing=False,
        model_init_kwargs=model, **batch, **data, **optim, **quiet,
    )  # fmt: skip
    trainer = TimedSFTTrainer(
        model=str(setup.model_dir), args=conf, train_dataset=trl_dataset(setup, processor, steps),
        processing_class=processor, callbacks=[clock],
    )  # fmt: skip
    trainer.remove_callback(PrinterCallback)
    return trainer


# ----------------------------------------------------------------------------- one run


def paired_run(
    setup: Setup,
    processor,
    micro: dict[str, int],
    steps: int,
    quiet: bool = False,
    keep_first: bool = False,
):
    """Both sides built afresh at their micro-batch sizes, ``steps`` ABBA pairs.

    Returns (r2dist side, TRL clock, trainer); every step's response tokens are
    checked equal on both sides."""
    clock = StepClock(quiet=quiet, keep_first=keep_first)
    trainer = trl_trainer(setup, processor, clock, micro["trl"], steps)
    clock.r2dist = R2distSide(setup, micro["r2dist"])
    if "baseline" in micro:
        clock.baseline = R2distSide(setup, micro["baseline"], baseline=True)
    trainer.train()
    for side in (clock.r2dist, clock.baseline):
        if side is not None and side.timings.tokens != clock.timings.tokens:
            raise BenchError(
                f"response tokens a step differ: {side.name} {side.timings.tokens}, TRL {clock.timings.tokens}"
            )
    return clock.r2dist, clock, trainer


# ----------------------------------------------------------------------------- checks


def check_same_rows(
    micro_batches: Sequence[dict],
    prompts: Sequence[EncodedPrompt],
    responses: Sequence[Sequence[int]],
) -> tuple[int, int, int]:
    """TRL's collated micro-batches (rows in step order) against r2dist's rows: each row's
    real tokens are r2dist's prompt + response, TRL's loss falls on exactly the
    response's positions (labels equal to its tokens, ``IGNORE`` elsewhere), and each
    micro-batch's pixel values and image grids are r2dist's for its rows.

    Returns the shortest and the longest prompt (tokens) and the last prompt's image tokens."""
    row = 0
    for b in micro_batches:
        n = b["input_ids"].shape[0]
        mine = prompts[row : row + n]
        if len(mine) < n:
            raise BenchError(f"TRL's step has more than r2dist's {len(prompts)} rows")
        for i in range(n):
            p, r = mine[i].input_ids, list(responses[row + i])
            real = b["input_ids"][i][b["attention_mask"][i].bool()].tolist()
            if real != p + r:
                raise BenchError(
                    f"row {row + i}: TRL's tokens differ from r2dist's prompt + response"
                )
            trained = (b["labels"][i] != IGNORE).nonzero().flatten().tolist()
            if (
                trained != list(range(len(p), len(p) + len(r)))
                or b["labels"][i][trained].tolist() != r
            ):
                raise BenchError(
                    f"row {row + i}: TRL's loss is not on exactly the response's tokens"
                )
        pixels = torch.cat([m.pixel_values for m in mine])
        grids = torch.cat([m.image_grid_thw for m in mine])
        if not (torch.equal(b["pixel_values"], pixels) and torch.equal(b["image_grid_thw"], grids)):
            raise BenchError(f"rows {row}-{row + n - 1}: TRL's images differ from r2dist's")
        row += n
    if row != len(prompts):
        raise BenchError(f"TRL's step has {row} rows, r2dist's {len(prompts)}")
    lengths = [len(p.input_ids) for p in prompts]
    return min(lengths), max(lengths), int(prompts[-1].mm_token_type_ids.count(1))


def check_same_work(setup: Setup, processor) -> tuple[dict[str, float], tuple[int, int, int]]:
    """One pair at the smallest micro-batch: TRL's step-0 rows against r2dist's, then
    both sides' step-0 loss and gradient norm (before clipping), the same weights and batch."""
    m = setup.args.micro_batches[0]
    side, clock, trainer = paired_run(
        setup, processor, {"r2dist": m, "trl": m}, 1, quiet=True, keep_first=True
    )
    shape = check_same_rows(clock.first_batches, *side.encoded(0))
    check = {
        "r2dist_loss": side.first_loss,
        "trl_loss": clock.first_loss,
        "r2dist_grad_norm": side.first_grad_norm,
        "trl_grad_norm": clock.first_grad_norm,
    }
    loss_tol, norm_tol = check_tolerances(setup.cfg, 1e-5, 1e-3)
    same_loss = math.isclose(check["r2dist_loss"], check["trl_loss"], rel_tol=loss_tol)
    same_norm = math.isclose(check["r2dist_grad_norm"], check["trl_grad_norm"], rel_tol=norm_tol)
    if not (same_loss and same_norm):
        raise BenchError(f"r2dist and TRL differ on the same batch: {check}")
    return check, shape


# ----------------------------------------------------------------------------- report


def relative(check: dict[str, float], name: str) -> float:
    """|r2dist - TRL| / |TRL| of one figure of the loss check."""
    return abs(check[f"r2dist_{name}"] - check[f"trl_{name}"]) / abs(check[f"trl_{name}"])


def rates(timings: Timings, counts: Sequence[BatchTokens]) -> tuple[float, float]:
    """Median over steps of response and of total tokens per second."""
    pairs = list(zip(timings.step, counts, strict=True))
    return med([c.response / s for s, c in pairs]), med([c.total / s for s, c in pairs])


def report(
    args, setup: Setup, side: R2distSide, runs, best, shape, load, check, trial_lines
) -> dict:
    import transformers
    import trl

    r2, theirs = pooled([a for a, _, _ in runs]), pooled([b for _, b, _ in runs])
    counts = [c for _, _, cs in runs for c in cs]
    r2_step, trl_step = med(r2.step), med(theirs.step)
    low, high = bootstrap_ratio([(a.step, b.step) for a, b, _ in runs], args.seed)
    r2_rates, trl_rates = rates(r2, counts), rates(theirs, counts)
    tiny = setup.cfg.model.tiny
    lines = [
        f"SFT step: r2dist (learner={setup.cfg.learner.backend}) vs TRL {trl.__version__} SFTTrainer; "
        f"ABBA, {args.runs} runs x ({args.warmup} warm-up + {args.steps} timed) step pairs",
        f"  torch {torch.__version__}, transformers {transformers.__version__}, python "
        f"{platform.python_version()}; {args.threads} threads on {os.cpu_count()} CPUs, load "
        f"average {load[0]:.1f} -> {load[1]:.1f}",
        f"  tiny Qwen2.5-VL (hidden {tiny.hidden_size}, {tiny.num_layers} layers); image+text "
        f"prompts of {shape[0]}-{shape[1]} tokens ({shape[2]} image); B={args.batch} samples a "
        f"step, micro-batch r2dist {best['r2dist']} / TRL {best['trl']} (best of "
        f"{args.micro_batches}), lr {args.lr}",
        "  TRL: padded micro-batches with completion_only_loss (packing and padding_free: "
        "refused for vision datasets by TRL 1.20)",
    ]
    if args.override:
        lines.append(f"  r2dist overrides: {' '.join(args.override)}")
    if side.patches_linear:
        lines.append(
            "  r2dist runs with DeepSpeed's process-wide F.linear replacement, TRL without"
        )
    lines += trial_lines
    lines.append(
        f"  loss check on step 0's batch: loss r2dist {check['r2dist_loss']:.7f} / TRL "
        f"{check['trl_loss']:.7f} (relative difference {relative(check, 'loss'):.1e}), grad "
        f"norm r2dist {check['r2dist_grad_norm']:.7f} / TRL {check['trl_grad_norm']:.7f} "
        f"({relative(check, 'grad_norm'):.1e})"
    )
    rows = [
        ("TRL data loading (collator, images)", None, med(theirs.phases["data"])),
        ("whole step, median (s)", r2_step, trl_step),
        ("whole step, min (s)", min(r2.step), min(theirs.step)),
        ("whole step, max (s)", max(r2.step), max(theirs.step)),
        ("response tokens / s (median)", r2_rates[0], trl_rates[0]),
        ("total tokens / s (median)", r2_rates[1], trl_rates[1]),
        ("peak RSS in a step, median (MiB)", med(r2.rss_mib), med(theirs.rss_mib)),
    ]
    lines.append(f"  {'median over all timed steps':40} {'r2dist':>9} {'TRL':>9}")
    lines += [
        f"  {n:40} {'-' if a is None else f'{a:.3f}' if a < 100 else f'{a:.0f}':>9} "
        f"{f'{b:.3f}' if b < 100 else f'{b:.0f}':>9}"
        for n, a, b in rows
    ]
    lines.append(
        f"  a step: {med([c.response for c in counts]):.0f} response / {med([c.total for c in counts]):.0f} "
        f"real tokens; TRL's forwards hold {med([c.padded for c in counts]):.0f} padded"
    )
    per_run = ", ".join(f"{med(a.step) / med(b.step):.3f}" for a, b, _ in runs)
    lines.append(
        f"  ratio r2dist / TRL = {r2_step / trl_step:.3f}, 95 % interval [{low:.3f}, {high:.3f}] "
        f"over {len(r2.step)} pairs in {len(runs)} runs (per run: {per_run})"
    )
    if len(r2.step) < 20 or len(runs) < 3:
        lines.append("  (fewer than 20 pairs or 3 runs: the interval is indicative only)")
    print("\n".join(lines))
    return {
        "r2dist_step_s": round(r2_step, 4),
        "trl_step_s": round(trl_step, 4),
        "ratio": round(r2_step / trl_step, 3),
        "ratio_ci95": [round(low, 3), round(high, 3)],
        "pairs": len(r2.step),
        "runs": len(runs),
        "micro_batch": best,
        "r2dist_response_tokens_per_s": round(r2_rates[0], 1),
        "trl_response_tokens_per_s": round(trl_rates[0], 1),
        "r2dist_total_tokens_per_s": round(r2_rates[1], 1),
        "trl_total_tokens_per_s": round(trl_rates[1], 1),
        "trl_data_s": round(med(theirs.phases["data"]), 4),
        "r2dist_peak_rss_mib": round(med(r2.rss_mib), 1),
        "trl_peak_rss_mib": round(med(theirs.rss_mib), 1),
        "trl_supports": {"packing": False, "padding_free": False, "completion_only_loss": True},
        "r2dist_steps_s": [[round(x, 3) for x in a.step] for a, _, _ in runs],
        "trl_steps_s": [[round(x, 3) for x in b.step] for _, b, _ in runs],
        "loss_check": {k: float(f"{v:.9g}") for k, v in check.items()},
        "overrides": args.override,
        "loadavg": [round(x, 2) for x in load],
    }


def baseline_micro_batch(setup: Setup) -> tuple[int, list[str]]:
    """The baseline side's fastest micro-batch of ``--micro-batches``, by the same short
    trial as the other sides' (alone: no TRL steps between; its first step is the warm-up)."""
    args, trial = setup.args, {}
    for m in args.micro_batches:
        side = R2distSide(setup, m, baseline=True)
        for k in range(1 + args.trial_steps):
            side.step(k, quiet=True)
        trial[m] = med(side.timings.step[1:])
        del side
        release()
    best = min(trial, key=trial.get)
    shown = "  ".join(f"M={m} {t:.3f}{' *' if m == best else ''}" for m, t in trial.items())
    return best, [f"  baseline micro-batch trial ({args.trial_steps} untimed steps alone): {shown}"]


def baseline_report(args, runs, baselines, micro_batch: int) -> dict:
    """r2dist against its baseline side (the same runs' steps, paired as timed): the
    speed-up baseline / r2dist with the two-level bootstrap interval."""
    mine, before = pooled([a for a, _, _ in runs]), pooled(baselines)
    counts = [c for _, _, cs in runs for c in cs]
    low, high = bootstrap_ratio([(b.step, a.step) for (a, _, _), b in zip(runs, baselines, strict=True)], args.seed)
    speedup = med(before.step) / med(mine.step)
    rate = rates(before, counts)
    print(
        f"  baseline ({' '.join(args.baseline)}; micro-batch {micro_batch}): step {med(before.step):.3f} s, "
        f"{rate[0]:.0f} response / {rate[1]:.0f} total tokens/s, peak RSS {med(before.rss_mib):.0f} MiB\n"
        f"  speed-up baseline / r2dist = {speedup:.3f}, 95 % interval [{low:.3f}, {high:.3f}]"
    )
    return {
        "baseline": args.baseline,
        "baseline_micro_batch": micro_batch,
        "baseline_step_s": round(med(before.step), 4),
        "baseline_response_tokens_per_s": round(rate[0], 1),
        "baseline_total_tokens_per_s": round(rate[1], 1),
        "baseline_peak_rss_mib": round(med(before.rss_mib), 1),
        "speedup": round(speedup, 3),
        "speedup_ci95": [round(low, 3), round(high, 3)],
        "baseline_steps_s": [[round(x, 3) for x in b.step] for b in baselines],
    }


def run(args: argparse.Namespace) -> dict:
    setup = prepare(args)
    processor = trl_processor(setup.model_dir)
    check, shape = check_same_work(setup, processor)
    release()
    best, trial_lines = pick_micro_batches(setup, processor, paired_run)
    if args.baseline:
        best["baseline"], lines = baseline_micro_batch(setup)
        trial_lines += lines
    load0 = os.getloadavg()[0]
    runs, baselines = [], []
    for i in range(args.runs):
        side, clock, trainer = paired_run(setup, processor, best, setup.steps)
        w = args.warmup
        runs.append((side.timings.timed(w), clock.timings.timed(w), clock.counts[w:]))
        if clock.baseline is not None:
            baselines.append(clock.baseline.timings.timed(w))
        if i + 1 < args.runs:  # the last run's r2dist side stays for the profile
            del side, clock, trainer
            release()
    load = (load0, os.getloadavg()[0])
    result = report(args, setup, side, runs, best, shape, load, check, trial_lines)
    if baselines:
        result.update(baseline_report(args, runs, baselines, best["baseline"]))
    if args.profile_steps:
        dump = args.work_dir / "r2dist_sft_step.prof"
        print("\n".join(profile_r2dist(side, setup.steps, args.profile_steps, dump)))
    return result


def main(argv: list[str] | None = None) -> int:
    return run_bench("bench_sft", parse_args(argv), run)


if __name__ == "__main__":
    sys.exit(main())
