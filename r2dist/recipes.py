"""Recipes: YAML files merged over the typed schema in ``r2dist.config``.

A recipe lists only what it changes from the defaults in ``Config``; it may
``extends: other`` (a chain, cycles refused). Dotted ``key=value`` overrides
come last. Every value is checked as it is applied, leaf by leaf, so an error
names the exact key and the file (or override) that set it; a typo gets a
close-match suggestion instead of being silently ignored. The resolved config
then goes through ``r2dist.validate`` (choices, ranges, cross-field rules),
which names the same origin for every key.

Local paths come out absolute (``absolute_paths``): the driver resolves them
once against its working directory, so actors on other nodes (or in another
working directory, as under ``ray job submit``) read the same files, and
``config.yaml`` records where the run really wrote.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
import re
import typing
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

import r2dist
from r2dist.config import Config
from r2dist.rehearsal import REHEARSAL_LAYER
from r2dist.validate import RecipeError, shown, validate

RECIPES_ENV = "R2DIST_RECIPES"
_SUFFIXES = (".yaml", ".yml")


def recipe_dirs() -> list[Path]:
    """Directories searched for recipe names: ``$R2DIST_RECIPES`` entries first, then the repo's."""
    extra = [Path(p).expanduser() for p in os.environ.get(RECIPES_ENV, "").split(os.pathsep) if p]
    return [*extra, Path(r2dist.__file__).resolve().parent.parent / "recipes"]


SWEEPS_DIR = "sweeps"  # recipes/sweeps/ holds sweep files (r2dist.sweep), not recipes


def available_recipes() -> list[str]:
    """Names (relative paths without suffix, searched recursively) of every findable recipe."""
    names = set()
    for root in recipe_dirs():
        if root.is_dir():
            for path in root.rglob("*"):
                rel = path.relative_to(root)
                if path.suffix in _SUFFIXES and path.is_file() and rel.parts[0] != SWEEPS_DIR:
                    names.add(rel.with_suffix("").as_posix())
    return sorted(names)


def load_config(recipe: str, overrides: Sequence[str] = (), resolve_names: bool = False) -> Config:
    """Resolve ``recipe`` (a name or a YAML path), its ``extends`` chain and ``overrides``.

    ``resolve_names``: the run is about to start here, so every path and function the
    config names must resolve now (``r2dist.names``), not later in a worker.
    """
    cfg = OmegaConf.structured(Config)
    origin: dict[str, str] = {}
    rank: dict[str, int] = {}  # the layer that set each key; the command line is one layer
    chain, given = _recipe_chain(recipe), list(_override_layers(overrides))
    if _asks_rehearsal([*chain, *given]):
        chain.append(("the rehearsal layer (r2dist/rehearsal.py)", REHEARSAL_LAYER))
    for i, (source, layer) in enumerate([*chain, *given]):
        for key, value in _leaves(layer, Config, "", source):
            _apply(cfg, key, value, source)
            origin[key], rank[key] = source, min(i, len(chain))
    try:
        result = OmegaConf.to_object(cfg)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", "") or "?"
        problem = str(exc).splitlines()[0]
        raise RecipeError(f"key '{key}' in {origin.get(key, 'the recipe')}: {problem}") from None
    assert isinstance(result, Config)
    return validate(_with_term_weights(absolute_paths(result)), origin, resolve_names, rank)


def _with_term_weights(cfg: Config) -> Config:
    """``cfg`` with every reward term's weight written out (the recipe's or the term's
    default), so a run's saved config says what it trained with."""
    from r2dist.rewards.terms import TERMS

    weights = {name: t.weight for name, t in TERMS.items()} | cfg.reward.weights
    return dataclasses.replace(cfg, reward=dataclasses.replace(cfg.reward, weights=weights))


def _asks_rehearsal(layers: Sequence[tuple[str, dict[str, Any]]]) -> bool:
    """Whether the last layer that sets ``rehearsal`` sets it true."""
    values = [layer["rehearsal"] for _, layer in layers if "rehearsal" in layer]
    return bool(values) and values[-1] is True


RESUME_WORDS = ("auto", "none")  # resume values that are not a path


def _absolute(path: str, cwd: Path) -> str:
    """``path`` with ``~`` expanded, joined to ``cwd`` and normalised; empty stays empty.

    ``abspath`` rather than ``resolve``: a symlink such as ``/shared`` keeps its name,
    which other nodes may mount at a different real path.
    """
    if not path:
        return path
    return os.path.normpath(os.path.join(cwd, os.path.expanduser(path)))


def _is_local_model(name: str, cwd: Path) -> bool:
    """A model path rather than a hub id: it exists here or is spelled as a path.

    ``Qwen/Qwen2.5-VL-7B-Instruct`` stays a hub id unless such a directory exists
    here (where HF would load it too); ``tiny`` is the built-in random model.
    """
    if not name or name == "tiny":
        return False
    return name.startswith((".", "/", "~")) or (cwd / os.path.expanduser(name)).exists()


def absolute_paths(cfg: Config, cwd: str | Path | None = None) -> Config:
    """A copy of ``cfg`` whose local paths are absolute (relative ones are taken from ``cwd``)."""
    base = Path.cwd() if cwd is None else Path(cwd)
    out = dataclasses.replace(
        cfg,
        output_dir=_absolute(cfg.output_dir, base),
        data=dataclasses.replace(
            cfg.data,
            train_path=_absolute(cfg.data.train_path, base),
            eval_path=_absolute(cfg.data.eval_path, base),
            cache_dir=_absolute(cfg.data.cache_dir, base),
        ),
    )
    if cfg.resume not in RESUME_WORDS:
        out.resume = _absolute(cfg.resume, base)
    if _is_local_model(cfg.model.name_or_path, base):
        name = _absolute(cfg.model.name_or_path, base)
        out.model = dataclasses.replace(cfg.model, name_or_path=name)
    return out


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """The config as plain nested dicts and lists (for YAML, JSON and wandb)."""
    return dataclasses.asdict(cfg)


def config_text(cfg: Config) -> str:
    """The resolved config as YAML; it loads back as a recipe to the same ``Config``."""
    text = yaml.safe_dump(config_to_dict(cfg), sort_keys=False, default_flow_style=False)
    return "# resolved r2dist config: every value, defaults included\n" + text


def save_config(cfg: Config, path: str | Path) -> None:
    """Write ``config_text(cfg)`` to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(config_text(cfg))


# --- finding and reading recipe files ----------------------------------------------------------


def _display(path: Path) -> str:
    """A path as the user would type it: relative to the working directory when inside it."""
    try:
        return path.resolve().relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return str(path)


def _find(name: str, origin: Path | None) -> Path:
    """The file for a recipe name or path; ``origin`` is the file that extends it, if any."""
    near = origin.parent if origin is not None else None
    if name.endswith(_SUFFIXES):
        candidates = [Path(name).expanduser()]
        if near is not None and not Path(name).is_absolute():
            candidates.insert(0, near / name)
    else:
        roots = ([near] if near is not None else []) + recipe_dirs()
        candidates = [root / f"{name}{suffix}" for root in roots for suffix in _SUFFIXES]
    for path in candidates:
        if path.is_file():
            return path.resolve()
    where = f" (extended by {_display(origin)})" if origin is not None else ""
    listing = ", ".join(available_recipes()) or "none"
    raise RecipeError(f"unknown recipe '{name}'{where}; available: {listing}")


def _read(path: Path) -> dict[str, Any]:
    """One YAML file as a mapping; malformed YAML is reported with its line."""
    try:
        data = OmegaConf.load(path)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise RecipeError(f"malformed YAML in {_display(path)}{line}: {problem}") from None
    except OmegaConfBaseException as exc:
        raise RecipeError(f"cannot read {_display(path)}: {exc}") from None
    if not isinstance(data, DictConfig):
        raise RecipeError(f"{_display(path)} must hold a mapping of config keys")
    container = OmegaConf.to_container(data, resolve=False)
    assert isinstance(container, dict)
    return container


def _recipe_chain(recipe: str) -> list[tuple[str, dict[str, Any]]]:
    """(source, layer) from the root of the ``extends`` chain down to ``recipe`` itself."""
    chain: list[tuple[str, dict[str, Any]]] = []
    seen: list[Path] = []
    path = _find(recipe, None)
    while True:
        if path in seen:
            loop = " -> ".join(_display(p) for p in [*seen, path])
            raise RecipeError(f"recipe cycle: {loop}")
        seen.append(path)
        layer = _read(path)
        parent = layer.pop("extends", None)
        chain.append((_display(path), layer))
        if parent is None:
            return chain[::-1]
        if not isinstance(parent, str) or not parent:
            raise RecipeError(f"'extends' in {_display(path)} must be one recipe name or path")
        path = _find(parent, path)


def _parse_value(text: str, item: str) -> Any:
    """An override value as a YAML scalar or list; an empty value is the empty string."""
    if not text.strip():
        return ""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        raise RecipeError(f"cannot parse the value of override '{item}' as YAML") from None


def _override_layers(overrides: Sequence[str]) -> Iterator[tuple[str, dict[str, Any]]]:
    """Each ``a.b.c=value`` as its own nested layer, so errors name the override."""
    for item in overrides:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise RecipeError(f"override '{item}' must have the form key=value")
        layer: dict[str, Any] = {}
        node = layer
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = _parse_value(text, item)
        yield f"override '{item}'", layer


# --- checking keys and types ---------------------------------------------------------


def _fields(section: type) -> dict[str, Any]:
    """Field name -> resolved type of a schema dataclass."""
    hints = typing.get_type_hints(section)
    return {f.name: hints[f.name] for f in dataclasses.fields(section)}


def _all_keys(section: type, prefix: str = "") -> Iterator[str]:
    """Every dotted key of the schema below ``section``, sections included."""
    for name, kind in _fields(section).items():
        yield prefix + name
        if dataclasses.is_dataclass(kind):
            yield from _all_keys(kind, f"{prefix}{name}.")


# Keys removed from the schema and the key that replaced them (no silent translation:
# a run's config says what it trains with).
_RETIRED = (
    (re.compile(r"reward\.lambda_(\w+)"), "reward.weights.{0}"),
    (re.compile(r"reward\.use_(?!format$)(\w+)"), "reward.weights.{0} (0 turns the term off)"),
)


def _unknown_key(key: str, section: type, prefix: str, source: str) -> RecipeError:
    """An error for ``key`` naming the closest valid key of its section (or elsewhere)."""
    for old, new in _RETIRED:
        m = old.fullmatch(key)
        if m:
            return RecipeError(
                f"key '{key}' in {source} was replaced by '{new.format(*m.groups())}' "
                "(docs/method.md §4)"
            )
    valid = [prefix + name for name in _fields(section)]
    leaf = key.rsplit(".", 1)[-1]  # first: a right name in the wrong section, e.g. grpo.kl_coef
    close = [k for k in _all_keys(Config) if k.rsplit(".", 1)[-1] == leaf][:1]
    close = close or difflib.get_close_matches(key, valid, n=1, cutoff=0.6)
    hint = f"; did you mean '{close[0]}'?" if close else f"; valid keys: {', '.join(valid)}"
    return RecipeError(f"unknown key '{key}' in {source}{hint}")


def _type_name(kind: Any) -> str:
    if dataclasses.is_dataclass(kind):
        return "a section"
    return kind.__name__ if isinstance(kind, type) and not typing.get_args(kind) else str(kind)


def _leaves(
    layer: Mapping[str, Any], section: type, prefix: str, source: str
) -> Iterator[tuple[str, Any]]:
    """Dotted (key, value) pairs of a layer, checking every key against the schema."""
    fields = _fields(section)
    for name, value in layer.items():
        key = f"{prefix}{name}"
        if name not in fields:
            raise _unknown_key(key, section, prefix, source)
        kind = fields[name]
        if dataclasses.is_dataclass(kind):
            if value is None:  # an emptied section (all its lines commented out)
                continue
            if not isinstance(value, Mapping):
                raise RecipeError(f"key '{key}' in {source} is a section; got {shown(value)}")
            yield from _leaves(value, kind, f"{key}.", source)
        elif isinstance(value, Mapping) and typing.get_origin(kind) is dict:
            for item, v in value.items():  # one leaf per entry, so errors name the entry
                yield f"{key}.{item}", v
        elif isinstance(value, Mapping):
            raise RecipeError(f"key '{key}' in {source} expects {_type_name(kind)}, got a mapping")
        else:
            yield key, value


def _field_type(key: str) -> Any:
    kind: Any = Config
    for part in key.split("."):
        kind = typing.get_args(kind)[1] if typing.get_origin(kind) is dict else _fields(kind)[part]
    return kind


def _apply(cfg: DictConfig, key: str, value: Any, source: str) -> None:
    """Set one leaf; omegaconf converts what it safely can and refuses the rest."""
    try:
        OmegaConf.update(cfg, key, value, merge=True)
    except OmegaConfBaseException:
        expected = _type_name(_field_type(key))
        raise RecipeError(
            f"key '{key}' in {source} expects {expected}, got {shown(value)}"
        ) from None
