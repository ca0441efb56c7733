"""Every user-supplied name a run resolves later, resolved on the driver at load.

A function path, a dataset directory, a model, a checkpoint, the output and cache
directories: each is looked up here, before any worker starts, so a wrong one
stops the CLI with the same one line as a bad number (``r2dist.validate``: key,
where it was set, what is wrong, exit 2) instead of a traceback from a Ray
actor, from ``mkdir`` or from the hub client. Only the file system and the
import system are read; nothing is written. ``r2dist.recipes.load_config`` runs
these checks when asked (``resolve_names=True``: the CLI and each sweep trial),
not for every load: a recipe's paths name a cluster's shared storage, and a
sweep's later runs start from models its earlier runs have not written yet.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Iterator
from pathlib import Path

from r2dist.config import Config
from r2dist.recipes import RESUME_WORDS
from r2dist.validate import Problem, lookup

# Settings whose code lives in an optional package: (key, value) -> the module it imports.
PACKAGES = {
    ("model.attn_implementation", "flash_attention_2"): "flash_attn",
    ("rollout.engine", "vllm"): "vllm",
}


def name_problems(cfg: Config) -> Iterator[Problem]:
    """What is wrong with each name of ``cfg`` (its local paths already absolute)."""
    yield from _model_problems("model.name_or_path", cfg.model.name_or_path)
    if cfg.runtime == "local":  # under Ray the workers' nodes may hold packages the driver lacks
        yield from _package_problems(cfg)
    if cfg.reward.custom:
        yield from _function_problems("reward.custom", cfg.reward.custom)
    if cfg.data.source == "disk":
        for key in ("data.train_path", "data.eval_path"):
            yield from _dataset_problems(key, Path(lookup(cfg, key)))
    else:
        yield from _creatable_problems("data.cache_dir", Path(cfg.data.cache_dir), writable=False)
    if cfg.resume not in RESUME_WORDS:
        yield from _checkpoint_problems("resume", Path(cfg.resume))
    yield from _creatable_problems("output_dir", Path(cfg.output_dir), writable=True)


def _function_problems(key: str, spec: str) -> Iterator[Problem]:
    """A ``module:function`` must import here and name something callable (the reward
    workers import it the same way, ``r2dist.rewards.loader``)."""
    from r2dist.rewards.loader import import_function

    try:
        import_function(spec)
    except ValueError as exc:
        yield Problem(key, message=str(exc))


def _package_problems(cfg: Config) -> Iterator[Problem]:
    """An optional package a setting needs must be importable in this process, where
    runtime=local runs every worker."""
    for (key, value), module in PACKAGES.items():
        if lookup(cfg, key) == value and importlib.util.find_spec(module) is None:
            yield Problem(
                key,
                message=f"{value!r} needs the {module} package, which is not installed here "
                "(docs/gpu.md)",
            )


def _kind_problem(path: Path) -> str:
    """'' if ``path`` is a directory, else what it is instead."""
    if not os.path.exists(path):
        return f"{path} does not exist"
    if not os.path.isdir(path):
        return f"{path} is a file, not a directory"
    return ""


def _dataset_problems(key: str, path: Path) -> Iterator[Problem]:
    """A dataset directory holds ``samples.jsonl`` (``r2dist.data.io`` reads and checks
    the samples and their images before the run starts its workers)."""
    from r2dist.data.io import SAMPLES_FILE

    wrong = _kind_problem(path)
    if not wrong and not (path / SAMPLES_FILE).is_file():
        wrong = f"{path} is not a dataset directory (no {SAMPLES_FILE})"
    if wrong:
        yield Problem(key, message=f"{wrong}; expected a dataset directory (docs/data.md)")


def _model_problems(key: str, name: str) -> Iterator[Problem]:
    """``tiny``, a model directory (``config.json`` inside), or a hub id HF accepts."""
    if name == "tiny":
        return
    if os.path.isabs(name):  # a local path: recipes.absolute_paths made it absolute
        path = Path(name)
        wrong = _kind_problem(path)
        if not os.path.exists(path):
            wrong += " (the start model: train or download it first)"
        elif not wrong and not (path / "config.json").is_file():
            wrong = f"{path} is not a model directory (no config.json)"
        if wrong:
            yield Problem(key, message=f"{wrong}; expected 'tiny', a model directory or a hub id")
        return
    from huggingface_hub.errors import HFValidationError
    from huggingface_hub.utils import validate_repo_id

    try:
        validate_repo_id(name)
    except HFValidationError as exc:
        why = str(exc).split(". ")[0].rstrip(".")
        yield Problem(
            key,
            message=f"{name!r} is neither an existing path nor a hub id ({why}); expected "
            "'tiny', a model directory or a hub id such as Qwen/Qwen2.5-VL-7B-Instruct",
        )


def _checkpoint_problems(key: str, path: Path) -> Iterator[Problem]:
    """A complete ``checkpoints/step_N`` directory (``r2dist.train.checkpoint``)."""
    from r2dist.train.checkpoint import read_state

    wrong = _kind_problem(path)
    if not wrong:
        try:
            read_state(path)
        except (OSError, ValueError, TypeError) as exc:  # unreadable, not JSON, other keys
            wrong = str(exc)
    if wrong:
        yield Problem(key, message=f"{wrong}; expected 'auto', 'none' or a checkpoint directory")


def _creatable_problems(key: str, path: Path, writable: bool) -> Iterator[Problem]:
    """A directory that is there (writable, if the run writes into it whatever it holds)
    or that ``mkdir -p`` can make: its nearest existing ancestor a writable directory."""
    if os.path.exists(path):
        if not os.path.isdir(path):
            yield Problem(key, message=f"{path} is a file; expected a directory")
        elif writable and not os.access(path, os.W_OK | os.X_OK):
            yield Problem(key, message=f"{path} is not writable by this user")
        return
    parent = path.parent
    while not os.path.exists(parent):
        parent = parent.parent
    if not os.path.isdir(parent):
        yield Problem(key, message=f"cannot create {path}: {parent} is a file")
    elif not os.access(parent, os.W_OK | os.X_OK):
        yield Problem(key, message=f"cannot create {path}: {parent} is not writable by this user")
