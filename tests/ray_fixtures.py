"""A tiny dataset, model and config for the Ray runtime tests (not a test file).

Written by hand with ``DatasetWriter`` so the Ray tests do not depend on the
synthetic generator; 56x56 images give 4 image tokens, a hidden-32 model
keeps a DeepSpeed step to a few tens of milliseconds.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from PIL import Image

from r2dist.config import Config, ModelConfig, TinyModelConfig
from r2dist.data.io import DatasetWriter, load_dataset
from r2dist.data.prompts import build_prompt_text, sft_response
from r2dist.data.schema import EgoState, Sample
from r2dist.models.loading import build_tiny

TESTS = Path(__file__).resolve().parent


def start_local_ray(num_cpus: int, num_gpus: int = 0, env: dict[str, str] | None = None) -> None:
    """A private Ray cluster whose workers can import the tests' helper modules
    (``ray_rewards`` and the like). Logical GPUs let colocated layouts place;
    ``env``: more environment variables for every worker (a fault file)."""
    import os

    import ray

    path = os.pathsep.join(p for p in (str(TESTS), os.environ.get("PYTHONPATH", "")) if p)
    ray.init(
        address="local",
        num_cpus=num_cpus,
        num_gpus=num_gpus,
        include_dashboard=False,
        runtime_env={"env_vars": {"PYTHONPATH": path, **(env or {})}},
    )


def write_dataset(out: Path, n: int, seed: int = 0) -> Path:
    """``n`` straight-ish drives at random speeds with random 56x56 images."""
    rng = np.random.default_rng(seed)
    with DatasetWriter(out) as writer:
        for i in range(n):
            v = float(rng.uniform(2.0, 10.0))
            history = tuple(
                EgoState(t, v * t, 0.0, 0.0, v, (0.0, 0.0), 0.0) for t in (-1.0, -0.5, 0.0)
            )
            future = np.array([[v * 0.5 * (k + 1), 0.1 * k] for k in range(6)])
            meta = {"source": "test", "scenario": "straight"}
            sample = Sample(f"s{i}", "", history, future, tuple(() for _ in range(6)), None, meta)
            pixels = rng.integers(0, 255, (56, 56, 3), dtype=np.uint8)
            writer.add(sample, Image.fromarray(pixels))
    return out


def tiny_config(root: Path, **sections) -> Config:
    """A Config for the tiny model; ``sections`` replace fields per section, e.g.
    ``learner={"num_ranks": 2}``."""
    cfg = Config(output_dir=str(root / "run"), runtime="ray")
    cfg.model = ModelConfig(
        tiny=TinyModelConfig(32, 2, 2, 1, 64, 32, 1, 2, 300), min_pixels=3136, max_pixels=3136
    )
    cfg.data.prompt_style, cfg.data.cot_style, cfg.data.decimals = "brief", "brief", 1
    cfg.rollout = dataclasses.replace(cfg.rollout, group_size=2, max_new_tokens=8)
    cfg.grpo = dataclasses.replace(cfg.grpo, prompts_per_step=2, micro_batch_size=2, lr=1e-3)
    cfg.sft = dataclasses.replace(cfg.sft, batch_size=4, micro_batch_size=2, lr=1e-3)
    cfg.ray = dataclasses.replace(cfg.ray, address="local")
    for name, changes in sections.items():
        setattr(cfg, name, dataclasses.replace(getattr(cfg, name), **changes))
    return cfg


def build_world(root: Path, n: int = 6) -> tuple[dict[str, Path], Path]:
    """(splits, model_dir) under ``root``: one dataset used as train and eval."""
    data = write_dataset(root / "data", n)
    cfg = tiny_config(root)
    d = cfg.data
    corpus = []
    for s in load_dataset(data).samples:
        corpus += [
            build_prompt_text(s, d.prompt_style, d.decimals),
            sft_response(s, d.cot_style, d.decimals),
        ]
    model = build_tiny(cfg.model, corpus, root / "model", seed=0)
    return {"train": data, "eval": data}, model
