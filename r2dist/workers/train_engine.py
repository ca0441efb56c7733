"""The optimizer side of the learner: plain torch or DeepSpeed, one interface.

The learner's math (losses, micro-batching, logprobs) is written once against
this interface. ``torch`` is the fast path for one CPU process; ``deepspeed``
(ZeRO-3 over torch.distributed) is what the Ray learner group runs, and local
mode can run it too with a world of one rank.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import torch
from transformers import PreTrainedModel

from r2dist.models.loading import worker_device


@dataclass(frozen=True)
class OptimSpec:
    """What a stage asks of its optimizer (from SFTConfig or GRPOConfig)."""

    lr: float
    weight_decay: float
    max_grad_norm: float
    schedule: str
    warmup_steps: int
    min_lr_ratio: float
    total_steps: int
    micro_steps_per_step: int


def lr_factor(spec: OptimSpec, step: int) -> float:
    """Multiplier of the base lr at optimizer step ``step`` (0-based)."""
    if step < spec.warmup_steps:
        return (step + 1) / spec.warmup_steps
    if spec.schedule == "constant":
        return 1.0
    span = max(1, spec.total_steps - spec.warmup_steps)
    progress = min(1.0, (step - spec.warmup_steps) / span)
    floor = spec.min_lr_ratio
    if spec.schedule == "linear":
        return floor + (1 - floor) * (1 - progress)
    if spec.schedule == "cosine":
        return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress))
    raise ValueError(f"unknown lr schedule '{spec.schedule}' (cosine, linear, constant)")


class TrainEngine(Protocol):
    model: PreTrainedModel

    @property
    def device(self) -> torch.device: ...

    def __call__(self, **kwargs): ...
    def backward(self, loss: torch.Tensor) -> None: ...
    def step(self) -> float: ...
    def skip_step(self) -> None: ...
    def current_lr(self) -> float: ...
    def save_state(self, path: Path) -> None: ...
    def load_state(self, path: Path) -> None: ...
    def full_state_dict(self) -> dict[str, torch.Tensor]: ...
    def offload_states(self) -> None: ...
    def reload_states(self) -> None: ...


class TorchTrainEngine:
    """AdamW + LambdaLR + clipping in one process."""

    def __init__(self, model: PreTrainedModel, spec: OptimSpec):
        self.model = model.to(worker_device()).train()
        self.spec = spec
        self.optimizer = torch.optim.AdamW(
            [p for p in model.parameters() if p.requires_grad],
            lr=spec.lr,
            weight_decay=spec.weight_decay,
        )
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: lr_factor(spec, s)
        )

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def __call__(self, **kwargs):
        return self.model(**kwargs)

    def backward(self, loss: torch.Tensor) -> None:
        loss.backward()

    def step(self) -> float:
        """Clip and step; a non-finite gradient norm skips the update (returns it)."""
        params = [p for p in self.model.parameters() if p.requires_grad]
        norm = float(torch.nn.utils.clip_grad_norm_(params, self.spec.max_grad_norm))
        if math.isfinite(norm):
            self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        self.scheduler.step()
        return norm

    def skip_step(self) -> None:
        """Drop this step's gradients; the schedule advances as if it had run."""
        self.optimizer.zero_grad(set_to_none=True)
        self.scheduler.step()

    def current_lr(self) -> float:
        return float(self.optimizer.param_groups[0]["lr"])

    def save_state(self, path: Path) -> None:
        torch.save(
            {"optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict()},
            path / "optimizer.pt",
        )

    def load_state(self, path: Path) -> None:
        state = torch.load(path / "optimizer.pt", weights_only=False)
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])

    def full_state_dict(self) -> dict[str, torch.Tensor]:
        return {k: v.detach() for k, v in self.model.state_dict().items()}

    def offload_states(self) -> None:
        """Nothing to do: one process, and no engine shares its device."""

    def reload_states(self) -> None:
        """Nothing to do (see ``offload_states``)."""


def deepspeed_config(spec: OptimSpec, zero_stage: int, bf16: bool, offload: bool) -> dict:
    # memory_efficient_linear would patch torch's F.linear for the whole process
    # (the rollout and reference models too).
    zero: dict = {"stage": zero_stage, "memory_efficient_linear": False}
    if zero_stage == 3:
        zero["stage3_gather_16bit_weights_on_model_save"] = True
    if offload:
        zero["offload_optimizer"] = {"device": "cpu"}
    return {
        "train_micro_batch_size_per_gpu": 1,
        "gradient_accumulation_steps": spec.micro_steps_per_step,
        # The learner calls step() once per batch after all its backward() calls: with
        # DeepSpeed's managed accumulation, step() would update only every
        # gradient_accumulation_steps-th call.
        "managed_gradient_accumulation": False,
        "gradient_clipping": spec.max_grad_norm,
        "zero_optimization": zero,
        "bf16": {"enabled": bf16},
        "steps_per_print": 1 << 30,
        "wall_clock_breakdown": False,
    }


def ensure_single_process_group() -> None:
    """A world of one rank for DeepSpeed unless a launcher set up a larger one.

    A world of one always takes a fresh port: inherited MASTER_* variables may
    come from a parent process that is itself a rank and still holds its port
    (a training run launched from a test, a tool or a notebook that trained).
    """
    os.environ.setdefault("DS_ACCELERATOR", "cpu" if not torch.cuda.is_available() else "cuda")
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        return
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK="0", LOCAL_RANK="0", WORLD_SIZE="1"
    )


class DeepSpeedTrainEngine:
    """DeepSpeed (ZeRO-3 by default) around a client torch AdamW.

    The client optimizer avoids DeepSpeed's CPUAdam, whose first use JIT-compiles
    for half a minute. The loss passed to ``backward`` is already normalised over
    the whole accumulated batch, so DeepSpeed must not divide it again.
    """

    def __init__(
        self, model: PreTrainedModel, spec: OptimSpec, zero_stage: int, bf16: bool, offload: bool
    ):
        import deepspeed

        ensure_single_process_group()
        if not torch.distributed.is_initialized():
            deepspeed.init_distributed(dist_backend="nccl" if torch.cuda.is_available() else "gloo")
        self.spec = spec
        optimizer = torch.optim.AdamW(
            [p for p in model.parameters() if p.requires_grad],
            lr=spec.lr,
            weight_decay=spec.weight_decay,
        )
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(spec, s))
        self.engine, self.optimizer, _, self.scheduler = deepspeed.initialize(
            model=model,
            optimizer=optimizer,
            lr_scheduler=scheduler,
            config=deepspeed_config(spec, zero_stage, bf16, offload),
        )
        self.model = self.engine.module
        self.zero_stage = zero_stage

    @property
    def device(self) -> torch.device:
        return self.engine.device

    def __call__(self, **kwargs):
        return self.engine(**kwargs)

    def backward(self, loss: torch.Tensor) -> None:
        self.engine.backward(loss, scale_wrt_gas=False)

    def step(self) -> float:
        self.engine.step()
        norm = self.engine.get_global_grad_norm()
        return float(norm) if norm is not None else float("nan")

    def skip_step(self) -> None:
        """Drop this step's gradients; the schedule advances as if it had run.

        ``engine.zero_grad`` only clears ``param.grad``: the ZeRO optimizer's own
        zero_grad also restarts its accumulation window, so gradients already
        reduced into its partitions are overwritten, not added to, next time.
        """
        self.engine.zero_grad()
        self.engine.optimizer.zero_grad(set_to_none=True)
        self.scheduler.step()

    def current_lr(self) -> float:
        return float(self.engine.get_lr()[0])

    def save_state(self, path: Path) -> None:
        self.engine.save_checkpoint(str(path / "deepspeed"), tag="state")

    def load_state(self, path: Path) -> None:
        self.engine.load_checkpoint(
            str(path / "deepspeed"),
            tag="state",
            load_module_strict=True,
            load_lr_scheduler_states=True,
        )

    def full_state_dict(self) -> dict[str, torch.Tensor]:
        """The consolidated weights on rank 0 (``{}`` on the others).

        Under ZeRO-3 this is DeepSpeed's consolidated 16-bit state dict: gathered a
        layer at a time and moved to the CPU on rank 0, so no rank ever holds a
        second full copy on its device (a collective: every rank calls it).
        """
        if self.zero_stage == 3:
            return self.engine._zero3_consolidated_16bit_state_dict() or {}
        return {k: v.detach() for k, v in self.model.state_dict().items()}

    def offload_states(self) -> None:
        """ZeRO-3 optimizer states, fp32 master weights and gradients to CPU memory
        while a colocated engine generates on this GPU (DeepSpeed's own offload)."""
        if self.zero_stage == 3 and torch.cuda.is_available():
            self.engine.offload_states()

    def reload_states(self) -> None:
        if self.zero_stage == 3 and torch.cuda.is_available():
            self.engine.reload_states()
