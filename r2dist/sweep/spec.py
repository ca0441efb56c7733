"""A sweep file: a base recipe, stages trained once and shared, and variants as overrides.

    name: paper_small
    recipe: local                      # default recipe of every entry
    overrides: [data.synthetic_eval=1000]   # added to every run
    seeds: [0, 1, 2]                   # each shared stage and variant runs once per seed
    baseline: sft_grpo                 # what the report pairs every variant with
    contrasts: {rl_vs_sft: [sft_grpo, sft_only]}   # also paired directly: a minus b
    max_concurrent: 2                  # trials at once (default 1; --max-concurrent wins)
    cpus_per_trial: 1                  # CPUs each trial reserves (default 2; --cpus-per-trial wins)
    shared:                            # trained once per seed, reused by the variants
      sft: {overrides: [stages=[sft]]}
    variants:
      sft_only: {shared: sft}          # the shared run's own evaluation
      grpo_from_base: {overrides: [stages=[grpo]]}
      sft_grpo: {from: sft}            # stages=[grpo] from the shared run's SFT model
      no_pos: {from: sft, overrides: [reward.weights.pos=0], group: rewards, paper_l2: 0.53}
      sft_more: {continue: sft, overrides: [sft.steps=1600, sft.schedule_steps=600]}
      no_tem: {from: sft, overrides: [reward.weights.tem=0], seeds: [0]}   # fewer seeds

A variant with ``from`` starts GRPO from that shared run's exported SFT model
(its KL reference too); its own overrides come last, so ``stages=[sft]`` there
trains SFT again from that model with a fresh optimizer and schedule. A variant
with ``continue`` instead resumes the shared run's last checkpoint
(``resume=PATH``): the same stage from its step, with its optimizer state and
schedule position, so its overrides give the new length (``sft.steps``) and,
to keep the old schedule's end rather than stretch it, ``sft.schedule_steps``. Every run of a seed uses the same held-out scenes, the
recipe's evaluation split. ``group`` and ``paper_l2`` are for the report only.

An entry's own ``seeds`` (a subset of the sweep's) runs it at those seeds only, so a
sweep can spend its seeds on the comparisons that need them; the baseline runs every
seed, and a variant's seeds must be among those of the shared run it starts from.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from r2dist.config import Config
from r2dist.recipes import load_config
from r2dist.train.start import stage_steps, step_offsets

SPEC_KEYS = {
    "name", "recipe", "overrides", "seeds", "baseline", "shared", "variants", "paper",
    "max_concurrent", "cpus_per_trial", "contrasts",
}  # fmt: skip
SHARED_KEYS = {"recipe", "overrides", "seeds"}
VARIANT_KEYS = {"recipe", "overrides", "from", "continue", "shared", "group", "paper_l2", "seeds"}
STARTS = ("from", "continue", "shared")  # at most one: where a variant's run begins


class SweepError(ValueError):
    """A malformed sweep file: the message names the file and the entry."""


@dataclass(frozen=True)
class Run:
    """One r2dist run of the sweep: a shared stage or a variant, for one seed."""

    kind: str  # "shared" | "variant"
    name: str
    seed: int
    recipe: str
    overrides: tuple[str, ...]
    output_dir: str

    @property
    def key(self) -> str:
        return f"{self.kind}/{self.name}/seed{self.seed}"


@dataclass(frozen=True)
class Variant:
    name: str
    group: str
    paper_l2: float | None
    shared: str | None  # reported from this shared run (it trains nothing of its own)
    start: str | None = None  # the shared run this variant's run starts from (from/continue)
    seeds: tuple[int, ...] = ()  # the seeds it runs at (the sweep's, or its own subset)


@dataclass
class Sweep:
    name: str
    path: Path
    seeds: list[int]
    baseline: str
    shared_runs: list[Run] = field(default_factory=list)
    variant_runs: list[Run] = field(default_factory=list)
    variants: dict[str, Variant] = field(default_factory=dict)
    paper: dict[str, Any] = field(default_factory=dict)  # the paper's baseline figures
    max_concurrent: int = 1  # what the sweep was sized for on its machine
    cpus_per_trial: float = 2.0
    contrasts: dict[str, tuple[str, str]] = field(default_factory=dict)  # name: (a, b), a - b

    def seeds_of(self, variant: str) -> list[int]:
        """The seeds ``variant`` ran at."""
        return list(self.variants[variant].seeds)

    def shared_run(self, name: str, seed: int) -> Run:
        """The shared stage ``name``'s run at ``seed``."""
        return next(r for r in self.shared_runs if r.name == name and r.seed == seed)

    def run_of(self, variant: str, seed: int) -> Run:
        """The run whose last evaluation stands for ``variant`` at ``seed``."""
        v = self.variants[variant]
        runs = self.shared_runs if v.shared else self.variant_runs
        name = v.shared or variant
        return next(r for r in runs if r.name == name and r.seed == seed)

    def config(self, run: Run) -> Config:
        """One run's resolved, validated config; an error names the file and the run."""
        try:
            return load_config(run.recipe, list(run.overrides))
        except ValueError as exc:
            raise SweepError(f"{self.path}: {run.key}: {exc}") from None

    def configs(self) -> dict[str, Config]:
        """Every run's resolved, validated config (what --dry-run checks)."""
        return {run.key: self.config(run) for run in (*self.shared_runs, *self.variant_runs)}


def load_sweep(path: str | Path, out: str | Path) -> Sweep:
    """Parse ``path``; runs write under ``out`` (shared/<name>/seed<k>, trials/<name>/seed<k>)."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise SweepError(f"{path}: cannot read the sweep file ({exc})") from None
    if not isinstance(raw, Mapping):
        raise SweepError(f"{path}: a sweep file is a mapping with keys {sorted(SPEC_KEYS)}")
    _known(raw, SPEC_KEYS, str(path))
    for key in ("name", "recipe", "baseline", "variants"):
        if key not in raw:
            raise SweepError(f"{path}: missing key '{key}'")
    out = Path(out).resolve()
    common = _overrides(raw.get("overrides", []), f"{path}: overrides")
    seeds = raw.get("seeds", [0])
    if not (isinstance(seeds, list) and seeds and all(isinstance(s, int) for s in seeds)):
        raise SweepError(f"{path}: seeds must be a non-empty list of integers; got {seeds!r}")
    shared = raw.get("shared") or {}
    shared_seeds: dict[str, list[int]] = {}
    sweep = Sweep(
        str(raw["name"]), path, seeds, str(raw["baseline"]), paper=dict(raw.get("paper") or {}),
        max_concurrent=_positive(raw, "max_concurrent", 1, int, path),
        cpus_per_trial=_positive(raw, "cpus_per_trial", 2.0, (int, float), path),
    )  # fmt: skip
    for name, entry in shared.items():
        where = f"{path}: shared.{name}"
        entry = _entry(entry, SHARED_KEYS, where)
        shared_seeds[name] = _own_seeds(entry, seeds, where)
        for seed in shared_seeds[name]:
            sweep.shared_runs.append(
                _run("shared", name, seed, entry.get("recipe", raw["recipe"]), common,
                     _overrides(entry.get("overrides", []), where), out)
            )  # fmt: skip
    for name, entry in raw["variants"].items():
        where = f"{path}: variants.{name}"
        entry = _entry(entry, VARIANT_KEYS, where)
        starts = [ref for ref in STARTS if ref in entry]
        if len(starts) > 1:
            raise SweepError(f"{where}: {' and '.join(starts)} exclude each other")
        for ref in starts:
            if entry[ref] not in shared:
                raise SweepError(f"{where}: {ref} '{entry[ref]}' is not a shared stage ({sorted(shared)})")
        # a shared stage's own evaluation runs at that stage's seeds unless it names fewer
        default = {"seeds": shared_seeds[entry["shared"]]} if "shared" in entry else {}
        own_seeds = _own_seeds({**default, **entry}, seeds, where)
        for ref in starts:
            missing = sorted(set(own_seeds) - set(shared_seeds[entry[ref]]))
            if missing:
                raise SweepError(f"{where}: seeds {missing} are not among the seeds of {ref} '{entry[ref]}'")
        paper_l2 = entry.get("paper_l2")
        origin = entry.get("from", entry.get("continue"))
        sweep.variants[name] = Variant(
            name, str(entry.get("group", "")), paper_l2, entry.get("shared"), origin, tuple(own_seeds)
        )
        if "shared" in entry:
            continue
        for seed in own_seeds:
            start = _start(sweep, entry, seed)
            own = start + _overrides(entry.get("overrides", []), where)
            sweep.variant_runs.append(
                _run("variant", name, seed, entry.get("recipe", raw["recipe"]), common, own, out)
            )
    if sweep.baseline not in sweep.variants:
        raise SweepError(f"{path}: baseline '{sweep.baseline}' is not a variant ({sorted(sweep.variants)})")
    if list(sweep.variants[sweep.baseline].seeds) != seeds:
        raise SweepError(f"{path}: the baseline '{sweep.baseline}' runs every seed of the sweep ({seeds})")
    sweep.contrasts = _contrasts(raw.get("contrasts") or {}, sweep.variants, path)
    return sweep


def _contrasts(raw: Any, variants: Mapping[str, Variant], path: Path) -> dict[str, tuple[str, str]]:
    """``name: [a, b]`` pairs of variants the report also compares directly (a - b)."""
    if not isinstance(raw, Mapping):
        raise SweepError(f"{path}: contrasts is a mapping of name: [variant, variant]; got {raw!r}")
    out = {}
    for name, pair in raw.items():
        if not (isinstance(pair, list) and len(pair) == 2 and all(p in variants for p in pair)):
            raise SweepError(f"{path}: contrasts.{name}: two variants of {sorted(variants)}; got {pair!r}")
        if not set(variants[pair[0]].seeds) & set(variants[pair[1]].seeds):
            raise SweepError(f"{path}: contrasts.{name}: {pair[0]} and {pair[1]} share no seed")
        out[str(name)] = (pair[0], pair[1])
    return out


def _own_seeds(entry: Mapping, seeds: list[int], where: str) -> list[int]:
    """An entry's seeds: its own ``seeds`` (a subset of the sweep's, in the sweep's order) or all."""
    own = entry.get("seeds", seeds)
    if not (isinstance(own, list) and own and all(isinstance(s, int) and s in seeds for s in own)):
        raise SweepError(f"{where}: seeds must be a non-empty list of the sweep's seeds {seeds}; got {own!r}")
    return [s for s in seeds if s in own]


def _start(sweep: Sweep, entry: Mapping, seed: int) -> list[str]:
    """The overrides that start a variant's run where its ``from``/``continue`` says."""
    if "from" in entry:
        model = Path(sweep.shared_run(entry["from"], seed).output_dir) / "models" / "sft"
        return ["stages=[grpo]", f"model.name_or_path={model}"]
    if "continue" in entry:
        source = sweep.shared_run(entry["continue"], seed)
        cfg = sweep.config(source)
        stage, step = cfg.stages[-1], step_offsets(cfg, None)[cfg.stages[-1]] + stage_steps(cfg, cfg.stages[-1])
        checkpoint = Path(source.output_dir) / "checkpoints" / f"step_{step}"
        return [f"stages=[{stage}]", f"resume={checkpoint}"]
    return []


def _run(kind: str, name: str, seed: int, recipe: str, common: list[str], own: list[str], out: Path) -> Run:
    folder = out / ("shared" if kind == "shared" else "trials") / name / f"seed{seed}"
    overrides = (*common, f"seed={seed}", *own, f"output_dir={folder}")
    return Run(kind, name, seed, str(recipe), overrides, str(folder))


def _positive(raw: Mapping, key: str, default: float, kinds: type | tuple[type, ...], path: Path) -> Any:
    value = raw.get(key, default)
    if isinstance(value, bool) or not isinstance(value, kinds) or value <= 0:
        raise SweepError(f"{path}: {key} must be a positive number; got {value!r}")
    return value


def _entry(entry: Any, keys: set[str], where: str) -> dict[str, Any]:
    if entry is None:
        return {}
    if not isinstance(entry, Mapping):
        raise SweepError(f"{where}: a mapping with keys {sorted(keys)}; got {entry!r}")
    _known(entry, keys, where)
    return dict(entry)


def _known(mapping: Mapping, keys: set[str], where: str) -> None:
    unknown = sorted(set(mapping) - keys)
    if unknown:
        raise SweepError(f"{where}: unknown key(s) {unknown}; known: {sorted(keys)}")


def _overrides(value: Any, where: str) -> list[str]:
    if not isinstance(value, Sequence) or isinstance(value, str) or not all(isinstance(v, str) and "=" in v for v in value):
        raise SweepError(f"{where}: overrides are a list of key=value strings; got {value!r}")
    return list(value)
