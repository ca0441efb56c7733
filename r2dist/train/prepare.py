"""Before training: the datasets on disk and the initial model directory."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

from r2dist.config import Config
from r2dist.data.io import load_dataset
from r2dist.data.prompts import build_prompt_text, sft_response
from r2dist.durable import fsync_dir, fsync_tree

EVAL_SEED_OFFSET = 1_000_003  # the eval split is drawn from an independent stream


def prepare_data(cfg: Config) -> dict[str, Path]:
    """``{"train": dir, "eval": dir}``, generating synthetic sets once into the cache."""
    d = cfg.data
    if d.source == "disk":
        if not d.train_path or not d.eval_path:
            raise ValueError("data.source=disk needs data.train_path and data.eval_path")
        return {"train": Path(d.train_path), "eval": Path(d.eval_path)}
    cache = Path(os.path.expanduser(d.cache_dir))
    return {
        "train": synthetic_split(cache, d.synthetic_train, d.synthetic_seed, d.image_size),
        "eval": synthetic_split(cache, d.synthetic_eval, d.synthetic_seed + EVAL_SEED_OFFSET, d.image_size),
    }


def synthetic_split(cache: Path, n: int, seed: int, image_size: int) -> Path:
    """Generate into a temporary directory, then rename: a killed run leaves no half cache.

    Runs started together (a sweep's concurrent trials) may generate the same split at
    once: the first rename wins, and the others, finding the same key's split in
    place, drop their own copy and use it.
    """
    from r2dist.data.synthetic import GENERATOR_VERSION, generate_dataset

    key = json.dumps({"v": GENERATOR_VERSION, "n": n, "seed": seed, "size": image_size})
    out = cache / f"synthetic-{hashlib.sha256(key.encode()).hexdigest()[:12]}"
    if (out / "samples.jsonl").exists():
        return out
    tmp = out.with_name(out.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    generate_dataset(tmp, n, seed, image_size=image_size)
    try:
        tmp.rename(out)
    except OSError:
        if not (out / "samples.jsonl").exists():
            raise
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def prepare_model(cfg: Config, splits: dict[str, Path], output_dir: Path) -> Path | str:
    """The model to start from: an HF id or path, or the tiny model built once per run.

    The tiny model is built in a temporary directory and renamed into place, so a
    run killed while building it leaves nothing that a later run would take for it.
    """
    if cfg.model.name_or_path != "tiny":
        return cfg.model.name_or_path
    from r2dist.models.loading import build_tiny

    out = output_dir / "models" / "init"
    if (out / "config.json").exists():
        return out
    d = cfg.data
    train = load_dataset(splits["train"])
    corpus = []
    for sample in train.samples:
        corpus.append(build_prompt_text(sample, d.prompt_style, d.decimals, d.scene_hints))
        corpus.append(sft_response(sample, d.cot_style, d.decimals))
    for stale in out.parent.glob(f".{out.name}.tmp*"):  # killed builds (the run holds the lock)
        shutil.rmtree(stale, ignore_errors=True)
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    build_tiny(cfg.model, corpus, tmp, cfg.seed)
    fsync_tree(tmp)
    if out.exists():  # a partial directory written before models were built this way
        shutil.rmtree(out)
    tmp.rename(out)
    fsync_dir(out.parent)
    return out
