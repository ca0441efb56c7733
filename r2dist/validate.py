"""Every setting of a resolved ``Config`` checked once, at load, before any work.

Types are omegaconf's job (``r2dist.recipes``); this module checks values:
enumerated fields against the registries that interpret them (so a new KL
estimator or protocol is allowed the day it is registered), numeric ranges, and
the rules that tie fields together (stage order, what GRPO needs to learn
anything). A value that would make a run die late, or train nothing without a
word, fails here with one line naming the key, its value, where it was set and
what is allowed.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import itertools
import math
import os
import re
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from r2dist.config import Config, RayConfig, TinyModelConfig

STAGES = ("sft", "grpo")  # the order a run trains them in: GRPO starts from SFT's model
_CUSTOM_RE = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_][\w.]*")


class RecipeError(ValueError):
    """A recipe or override that cannot make a valid ``Config``; the message says why."""


@functools.cache
def choices() -> dict[str, tuple[Any, ...]]:
    """The allowed values of every enumerated field (for list fields, of each item).

    Taken from the registries that interpret them where one exists; the rest are
    if/else switches in their modules, listed here.
    """
    from r2dist.algo import AGG_MODES, KL_ESTIMATORS, STD_MODES
    from r2dist.data.prompts import COT_STYLES, PROMPT_STYLES
    from r2dist.driving.metrics import PROTOCOLS
    from r2dist.rewards.physics import STEERINGS, TRANSFORMS
    from r2dist.sync.backends import ENGINES

    return {
        "runtime": ("local", "ray"),
        "stages": STAGES,
        "data.source": ("synthetic", "disk"),
        "data.cot_style": COT_STYLES,
        "data.prompt_style": PROMPT_STYLES,
        "model.dtype": ("float32", "bfloat16"),  # what the learners run (DeepSpeed's bf16 flag)
        "model.attn_implementation": ("sdpa", "sdpa_gqa", "eager", "flash_attention_2"),
        "rollout.engine": ENGINES,
        "reward.transform": TRANSFORMS,
        "reward.steering": STEERINGS,
        "algorithm.advantage_std": tuple(STD_MODES),
        "algorithm.kl_estimator": tuple(KL_ESTIMATORS),
        "algorithm.loss_agg": tuple(AGG_MODES),
        "sft.schedule": ("cosine", "constant", "linear"),  # train_engine.lr_factor
        "grpo.schedule": ("cosine", "constant", "linear"),
        "learner.backend": ("deepspeed", "torch"),  # learner.build_train_engine
        "learner.zero_stage": (0, 1, 2, 3),
        "learner.mixed_precision": ("none", "bfloat16"),  # workers.precision.forward_precision
        "eval.protocols": PROTOCOLS,
        "logging.wandb_mode": ("offline", "online", "disabled"),
    }


@dataclass(frozen=True)
class Range:
    """A numeric rule: ``test(value)`` must hold; ``text`` says what is allowed."""

    test: Callable[[float], bool]
    text: str


def at_least(low: float, why: str = "") -> Range:
    return Range(
        lambda v: math.isfinite(v) and v >= low, f">= {low:g}" + (f" ({why})" if why else "")
    )


def above(low: float) -> Range:
    return Range(lambda v: math.isfinite(v) and v > low, f"> {low:g}")


def within(low: float, high: float, open_low: bool = False) -> Range:
    bracket = "(" if open_low else "["
    return Range(
        lambda v: math.isfinite(v) and (v > low if open_low else v >= low) and v <= high,
        f"in {bracket}{low:g}, {high:g}]",
    )


RANGES: dict[str, Range] = {
    "seed": at_least(0),
    "data.synthetic_train": at_least(1),
    "data.synthetic_eval": at_least(1),
    "data.image_size": within(28, 4096),  # one 28 px vision patch grid at least
    "data.decimals": within(0, 6),
    "model.min_pixels": at_least(28 * 28),
    "model.max_pixels": at_least(28 * 28),
    "rollout.num_workers": at_least(1),
    "rollout.group_size": at_least(2, "GRPO learns from how a prompt's G answers differ"),
    "rollout.temperature": above(0),
    "rollout.top_p": within(0, 1, open_low=True),
    "rollout.max_new_tokens": at_least(1),
    "rollout.tensor_parallel_size": at_least(1),
    "rollout.gpu_memory_utilization": within(0, 1, open_low=True),
    "reward.num_workers": at_least(1),
    "reward.timeout_s": above(0),
    "algorithm.kl_clamp": above(0),
    "algorithm.num_iterations": at_least(1),
    "algorithm.norm_length": at_least(0),
    "algorithm.max_staleness": at_least(0),
    "algorithm.behaviour_weight_cap": at_least(0),  # 0: no cap
    **{
        f"{stage}.{key}": rule
        for stage in STAGES
        for key, rule in {
            "steps": at_least(1),
            "micro_batch_size": at_least(1),
            "micro_batch_tokens": at_least(0),  # 0: micro_batch_size rows instead
            "lr": above(0),
            "min_lr_ratio": within(0, 1),
            "warmup_steps": at_least(0),
            "weight_decay": at_least(0),
            "max_grad_norm": at_least(0),  # 0: no clipping
        }.items()
    },
    "sft.batch_size": at_least(1),
    "sft.schedule_steps": at_least(0),  # 0: the schedule spans sft.steps
    "grpo.prompts_per_step": at_least(1),
    "grpo.log_samples_every": at_least(0),
    "learner.num_ranks": at_least(1),
    "learner.logprob_chunk": at_least(1),
    "eval.num_samples": at_least(0),
    "eval.max_new_tokens": at_least(1),
    "eval.batch_size": at_least(1),
    "eval.every_n_steps": at_least(0),
    "eval.num_plots": at_least(0),
    "logging.log_every": at_least(1),
    "checkpoint.every_n_steps": at_least(1),
    "checkpoint.keep_last": at_least(1, "0 would delete every checkpoint as it is written"),
    **{
        f"ray.{key}": at_least(0)
        for key in (
            "num_cpus_per_rollout",
            "num_gpus_per_rollout",
            "num_cpus_per_reward",
            "num_cpus_per_learner",
            "num_gpus_per_learner",
            "max_restarts",
        )
    },
    "ray.sync_bucket_mb": at_least(1),
    "ray.sync_timeout_s": above(0),
    "ray.placement_timeout_s": above(0),
}


def lookup(cfg: Config, key: str) -> Any:
    """The value of a dotted key; a key below a mapping field (``reward.weights.tem``) too."""
    value: Any = cfg
    for part in key.split("."):
        if isinstance(value, Mapping):
            if part not in value:
                raise AttributeError(key)
            value = value[part]
        else:
            value = getattr(value, part)
    return value


def shown(value: Any) -> str:
    return "null" if value is None else repr(value)


@dataclass(frozen=True)
class Problem:
    """What is wrong with one key: what is allowed (with an optional hint), or the
    message of the module that checked it."""

    key: str
    allowed: str = ""
    hint: str = ""
    message: str = ""


def _choice_problems(cfg: Config) -> Iterator[Problem]:
    for key, allowed in choices().items():
        value = lookup(cfg, key)
        for item in value if isinstance(value, list) else [value]:
            if item not in allowed:
                listing = ", ".join(repr(a) for a in allowed)
                close = difflib.get_close_matches(str(item), [str(a) for a in allowed], n=1)
                hint = f"did you mean '{close[0]}'?" if close else ""
                yield Problem(key, f"one of {listing}; got {item!r}", hint)


def _range_problems(cfg: Config) -> Iterator[Problem]:
    for key, rule in RANGES.items():
        value = lookup(cfg, key)
        if not rule.test(value):
            yield Problem(key, f"{rule.text}; got {shown(value)}")


def _stage_problems(cfg: Config) -> Iterator[Problem]:
    stages = cfg.stages
    if not stages:
        yield Problem("stages", "a non-empty list of sft, grpo; got []")
    elif len(set(stages)) != len(stages):
        yield Problem("stages", f"a list without repeats; got {stages}")
    elif stages != sorted(stages, key=STAGES.index):
        yield Problem(
            "stages", f"in the order sft, grpo (GRPO starts from the SFT model); got {stages}"
        )


def _rule_problems(cfg: Config) -> Iterator[Problem]:
    """Rules that tie fields together."""
    if not cfg.output_dir:
        yield Problem("output_dir", "a directory; got '' (an unset variable?)")
    if not cfg.resume:
        yield Problem("resume", "'auto', 'none' or a checkpoint directory; got ''")
    if not cfg.eval.protocols:
        yield Problem("eval.protocols", "a non-empty list of L2 protocols; got []")
    elif len(set(cfg.eval.protocols)) != len(cfg.eval.protocols):
        yield Problem("eval.protocols", f"a list without repeats; got {cfg.eval.protocols}")
    if cfg.model.max_pixels < cfg.model.min_pixels:
        yield Problem(
            "model.max_pixels",
            f">= model.min_pixels ({cfg.model.min_pixels}); got {cfg.model.max_pixels}",
        )
    if cfg.data.source == "disk":
        for key in ("data.train_path", "data.eval_path"):
            if not lookup(cfg, key):
                yield Problem(key, "a dataset directory when data.source=disk; got ''")
    if cfg.reward.custom and not _CUSTOM_RE.fullmatch(cfg.reward.custom):
        yield Problem("reward.custom", f"'module:function' or ''; got {cfg.reward.custom!r}")
    if "grpo" in cfg.stages and not cfg.reward.custom and not _reward_varies(cfg):
        yield Problem(
            "reward.use_format",
            "true while every reward.weights.<term> is 0: with no term on, every answer gets "
            "the same reward and GRPO trains nothing; got false",
        )
    if cfg.learner.prefix_sharing and cfg.model.gradient_checkpointing:
        yield Problem(
            "learner.prefix_sharing",
            "false with model.gradient_checkpointing=true: the prompts' key/value cache it "
            "builds on is turned off when layers are recomputed; got true",
        )
    if cfg.learner.prefix_sharing and cfg.grpo.micro_batch_tokens:
        yield Problem(
            "learner.prefix_sharing",
            "false with grpo.micro_batch_tokens > 0: shared-prefix micro-batches are whole "
            "groups (grpo.micro_batch_size // G of them), not packed by tokens; got true",
        )
    if cfg.learner.num_ranks > 1 and (cfg.runtime != "ray" or cfg.learner.backend != "deepspeed"):
        yield Problem(
            "learner.num_ranks",
            "1 unless runtime=ray and learner.backend=deepspeed (ZeRO over several ranks); "
            f"got {cfg.learner.num_ranks}",
        )


def _async_problems(cfg: Config) -> Iterator[Problem]:
    """Overlap needs rollout and learner on different devices: colocated, they take turns."""
    k = cfg.algorithm.max_staleness
    if k > 0 and cfg.runtime == "ray" and cfg.ray.colocate:
        yield Problem(
            "algorithm.max_staleness",
            "0 while ray.colocate=true: colocated rollout and learner share each GPU and take "
            "turns, so nothing can overlap; run the split layout (recipe=grpo_7b_async, or "
            f"grpo_7b_split with algorithm.max_staleness={k}); got {k}",
        )
    if k > 0 and cfg.rollout.sleep_when_idle:
        yield Problem(
            "rollout.sleep_when_idle",
            "false with algorithm.max_staleness > 0: an engine asleep in the learner phase "
            "cannot generate the next batch in it; got true",
        )
    if k > 0 and cfg.rollout.engine == "vllm" and cfg.rollout.temperature != 1.0:
        yield Problem(
            "rollout.temperature",
            "1.0 with rollout.engine=vllm and algorithm.max_staleness > 0: the decoupled "
            "objective divides by the behaviour log-probs, and vLLM returns the learner's "
            "quantity (log softmax of the logits over the whole vocabulary) only untempered "
            f"(logprobs_mode=raw_logprobs); got {cfg.rollout.temperature}",
        )


@dataclass(frozen=True)
class Inert:
    """A knob no code path reads while ``when(cfg)`` holds, which reads ``gates``: set
    away from its default there, it is refused rather than silently ignored.
    ``condition`` names the setting, ``why`` says what would have read it."""

    key: str
    gates: tuple[str, ...]
    when: Callable[[Config], bool]
    condition: str
    why: str


def _local(cfg: Config) -> bool:
    return cfg.runtime == "local"


def _local_not_vllm(cfg: Config) -> bool:
    return cfg.runtime == "local" and cfg.rollout.engine != "vllm"


_LOCAL = "with runtime=local"
_RUNTIME = ("runtime",)
_RAY_ONLY = "only the Ray runtime reads it, to place and supervise actors"
# Read under runtime=local with rollout.engine=vllm too: the in-process weight sync's
# buckets, and the GPU a sweep trial reserves for its engine (r2dist.sweep.runner).
_RAY_AND_LOCAL_VLLM = ("sync_bucket_mb", "num_gpus_per_learner")

INERT: tuple[Inert, ...] = (
    Inert("rollout.num_workers", _RUNTIME, _local, _LOCAL, "one rollout worker runs in-process"),
    Inert("reward.num_workers", _RUNTIME, _local, _LOCAL, "rewards are scored in-process, no pool"),
    Inert("reward.timeout_s", _RUNTIME, _local, _LOCAL, "only the Ray reward pool waits on actors"),
    *(
        Inert(f"ray.{f.name}", _RUNTIME, _local, _LOCAL, _RAY_ONLY)
        for f in dataclasses.fields(RayConfig)
        if f.name not in _RAY_AND_LOCAL_VLLM
    ),
    *(
        Inert(
            f"ray.{name}",
            ("runtime", "rollout.engine"),
            _local_not_vllm,
            "with runtime=local and rollout.engine=hf",
            "only the Ray runtime and the vLLM engine read it",
        )
        for name in _RAY_AND_LOCAL_VLLM
    ),
    Inert(
        "learner.zero_stage",
        ("learner.backend",),
        lambda c: c.learner.backend == "torch",
        "with learner.backend=torch",
        "only DeepSpeed shards with ZeRO",
    ),
    Inert(
        "learner.offload_optimizer",
        ("learner.backend",),
        lambda c: c.learner.backend == "torch",
        "with learner.backend=torch",
        "only DeepSpeed offloads the optimizer state",
    ),
    Inert(
        "learner.mixed_precision",
        ("model.dtype",),
        lambda c: c.model.dtype == "bfloat16",
        "with model.dtype=bfloat16",
        "bfloat16 weights already run every forward in bfloat16",
    ),
    Inert(
        "rollout.tensor_parallel_size",
        ("rollout.engine",),
        lambda c: c.rollout.engine == "hf",
        "with rollout.engine=hf",
        "only vLLM splits an engine over GPUs",
    ),
    Inert(
        "rollout.gpu_memory_utilization",
        ("rollout.engine",),
        lambda c: c.rollout.engine == "hf",
        "with rollout.engine=hf",
        "only vLLM reserves a share of GPU memory",
    ),
    *(
        Inert(
            f"data.{name}",
            ("data.source",),
            lambda c: c.data.source == "synthetic",
            "with data.source=synthetic",
            "the sets are generated into data.cache_dir",
        )
        for name in ("train_path", "eval_path")
    ),
    *(
        Inert(
            f"data.{name}",
            ("data.source",),
            lambda c: c.data.source == "disk",
            "with data.source=disk",
            "it shapes only generated sets",
        )
        for name in (
            "cache_dir",
            "synthetic_train",
            "synthetic_eval",
            "synthetic_seed",
            "image_size",
        )
    ),
    *(
        Inert(
            f"model.tiny.{f.name}",
            ("model.name_or_path",),
            lambda c: c.model.name_or_path != "tiny",
            "unless model.name_or_path=tiny",
            "only the built-in random model is built from it",
        )
        for f in dataclasses.fields(TinyModelConfig)
    ),
    *(
        Inert(
            f"algorithm.{name}",
            ("algorithm.kl_coef",),
            lambda c: c.algorithm.kl_coef == 0,
            "with algorithm.kl_coef=0",
            "no reference model is loaded and there is no KL term",
        )
        for name in ("kl_estimator", "kl_clamp")
    ),
    Inert(
        "algorithm.norm_length",
        ("algorithm.loss_agg",),
        lambda c: c.algorithm.loss_agg != "seq-mean-token-sum-norm",
        "unless algorithm.loss_agg=seq-mean-token-sum-norm",
        "no other aggregation normalises by a length",
    ),
    Inert(
        "algorithm.behaviour_weight_cap",
        ("algorithm.max_staleness",),
        lambda c: c.algorithm.max_staleness == 0,
        "with algorithm.max_staleness=0",
        "only stale batches carry behaviour log-probs to weight by",
    ),
    Inert(
        "reward.neg_floor",
        ("reward.transform",),
        lambda c: c.reward.transform != "neg",
        "unless reward.transform=neg",
        "inv and exp floor an unparseable answer at 0",
    ),
)


def _is_default(key: str, value: Any, default: Any) -> bool:
    """Whether ``value`` is ``default``; a path default also in the absolute form that
    ``r2dist.recipes.absolute_paths`` gives it (``~`` expanded)."""
    if value == default:
        return True
    return (
        isinstance(default, str)
        and default.startswith("~")
        and value == os.path.normpath(os.path.expanduser(default))
    )


@functools.cache
def _defaults(rehearsal: bool) -> Config:
    """The schema's defaults; with ``rehearsal``, the rehearsal layer's values too (it sets
    ``ray.address`` for any recipe, a local one included)."""
    from omegaconf import OmegaConf

    from r2dist.rehearsal import REHEARSAL_LAYER

    base = OmegaConf.structured(Config)
    merged = OmegaConf.merge(base, REHEARSAL_LAYER) if rehearsal else base
    result = OmegaConf.to_object(merged)
    assert isinstance(result, Config)
    return result


def _inert_problems(cfg: Config, rank: Mapping[str, int] | None) -> Iterator[Problem]:
    """Knobs set away from their default where nothing reads them.

    ``rank`` maps a key to the index of the layer that set it (recipe files from the root
    of the chain, the rehearsal layer, then the command line as one); without it, every
    key counts as set last. A knob is refused when its layer is not older than every
    layer that set its gates: a recipe's value stands when a later layer (an override of
    ``data.source``, a rehearsal's ``rollout.engine=hf``) chose the setting that silences it.
    """
    defaults = _defaults(cfg.rehearsal)
    for knob in INERT:
        value, default = lookup(cfg, knob.key), lookup(defaults, knob.key)
        if not knob.when(cfg) or _is_default(knob.key, value, default):
            continue
        if rank is None or rank.get(knob.key, -1) >= max(rank.get(g, -1) for g in knob.gates):
            yield Problem(
                knob.key,
                message=f"does nothing {knob.condition} ({knob.why}); got {shown(value)}, "
                f"leave it at {shown(default)}",
            )


def _reward_varies(cfg: Config) -> bool:
    """Whether some built-in reward term is on (an unknown term is reported elsewhere)."""
    from r2dist.rewards.terms import TERMS

    r = cfg.reward
    return r.use_format or any(r.weights.get(k, t.weight) != 0 for k, t in TERMS.items())


def _library_problems(cfg: Config) -> Iterator[Problem]:
    """The checks the algorithm and reward modules make of their own sections."""
    from r2dist.algo import check_algorithm_config
    from r2dist.rewards import check_reward_config

    checks: list[tuple[str, Callable[[], Any]]] = [
        ("algorithm", lambda: check_algorithm_config(cfg.algorithm)),
        ("reward", lambda: check_reward_config(cfg.reward)),
    ]
    for section, check in checks:
        try:
            check()
        except ValueError as exc:
            message = str(exc)
            named = [k for k in re.findall(r"\w+(?:\.\w+)+", message) if _is_key(cfg, k)]
            yield Problem(named[0] if named else section, message=message)


def _is_key(cfg: Config, key: str) -> bool:
    try:
        lookup(cfg, key)
    except AttributeError:
        return False
    return True


def problems(cfg: Config, rank: Mapping[str, int] | None = None) -> Iterator[Problem]:
    """Every problem of ``cfg``, choices first (a wrong name explains later failures)."""
    yield from _choice_problems(cfg)
    yield from _range_problems(cfg)
    yield from _stage_problems(cfg)
    yield from _rule_problems(cfg)
    yield from _async_problems(cfg)
    yield from _library_problems(cfg)
    yield from _inert_problems(cfg, rank)


def validate(
    cfg: Config,
    origin: Mapping[str, str] | None = None,
    resolve_names: bool = False,
    rank: Mapping[str, int] | None = None,
) -> Config:
    """Return ``cfg`` if every value is allowed, else raise RecipeError for the first problem.

    ``origin`` maps a dotted key to where it was set (a recipe file, an override), ``rank``
    to the index of that layer (``_inert_problems``). ``resolve_names``: also look up every
    path and function it names (``r2dist.names``), once its values are known to be allowed.
    """
    found = problems(cfg, rank)
    if resolve_names:
        from r2dist.names import name_problems

        found = itertools.chain(found, name_problems(cfg))
    for problem in found:
        raise RecipeError(describe(problem, (origin or {}).get(problem.key, "the defaults")))
    return cfg


def describe(problem: Problem, source: str) -> str:
    """One line: the key, where it was set, what is allowed and the value it has."""
    if problem.message:
        return f"key '{problem.key}' in {source}: {problem.message}"
    hint = f"; {problem.hint}" if problem.hint else ""
    return f"key '{problem.key}' in {source} must be {problem.allowed}{hint}"
