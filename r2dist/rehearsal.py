"""``rehearsal=true``: a GPU recipe's exact layout, run on a CPU machine.

The rehearsal keeps what decides whether a multi-GPU run can start and step:
the runtime, the learner world (ranks, ZeRO stage, DeepSpeed), the rollout and
reward workers, colocation, the GPU fractions (as logical Ray resources of a
private cluster), the stages, the controller and the sync layer. It swaps only
what a CPU cannot do, as the layer below says: the tiny model for the 7B (and
synthetic scenes for data the machine does not have), the HF engine for vLLM
(so vLLM's ``ipc`` transfer becomes ``shm`` and ``nccl`` becomes ``broadcast``,
the same sender lifecycle), gloo for NCCL, and two steps per stage. Values set
on the command line still win over the layer.
"""

from __future__ import annotations

from typing import Any

REHEARSAL_LAYER: dict[str, Any] = {
    "model": {
        "name_or_path": "tiny",
        "dtype": "float32",
        "gradient_checkpointing": False,
        "min_pixels": 3136,  # 56 x 56: 4 image tokens
        "max_pixels": 3136,
        "tiny": {
            "hidden_size": 64,
            "num_layers": 2,
            # Head size 32: the smallest vLLM's CPU attention has kernels for (16 is
            # refused), so `rollout.engine=vllm` rehearses on vLLM's CPU build too.
            "num_heads": 2,
            "num_kv_heads": 1,
            "intermediate_size": 128,
            "vision_hidden_size": 32,
            "vision_depth": 1,
            "vision_heads": 2,
            "vocab_size": 400,
        },
    },
    "data": {
        "source": "synthetic",
        "synthetic_train": 64,
        "synthetic_eval": 8,
        "prompt_style": "brief",
        "cot_style": "brief",
        "decimals": 1,
    },
    "rollout": {"engine": "hf", "max_new_tokens": 32, "sleep_when_idle": False},
    "sft": {"steps": 2},
    "grpo": {"steps": 2, "log_samples_every": 1},
    "eval": {"num_samples": 8, "max_new_tokens": 32, "batch_size": 8},
    "checkpoint": {"every_n_steps": 2},
    "ray": {"address": "local"},
    "logging": {"wandb_mode": "offline"},
}
