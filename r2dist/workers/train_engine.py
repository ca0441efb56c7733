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


@dataclass(frozen=True)
class StepResult:
    """One optimizer step: the gradient norm before clipping, and whether the update was
    skipped for a non-finite norm (the lr schedule advances either way)."""

    grad_norm: float
    skipped: bool


def clip_bound(spec: OptimSpec) -> float:
    """The gradient-norm bound: ``max_grad_norm`` <= 0 means no clipping, as DeepSpeed's
    ``gradient_clipping`` does (an infinite bound scales every gradient by 1)."""
    return spec.max_grad_norm if spec.max_grad_norm > 0 else math.inf


def decays(name: str, param: torch.nn.Parameter) -> bool:
    """Whether AdamW decays ``param``: biases and norm weights (fewer than 2 dims, or named
    *bias* / *norm*) are spared, as HF Trainer and TRL do. ``ds_shape``: the full shape of
    a parameter ZeRO-3 has already partitioned (its local data is then 1-D)."""
    ndim = len(getattr(param, "ds_shape", param.shape))
    lowered = name.lower()
    return ndim >= 2 and "bias" not in lowered and "norm" not in lowered


def param_groups(model: PreTrainedModel, weight_decay: float) -> list[dict]:
    """AdamW groups of the trainable parameters: decayed ones, then the rest at weight decay 0
    (empty groups left out)."""
    trainable = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    groups = [
        {"params": [p for n, p in trainable if decays(n, p)], "weight_decay": weight_decay},
        {"params": [p for n, p in trainable if not decays(n, p)], "weight_decay": 0.0},
    ]
    return [g for g in groups if g["params"]]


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
    def step(self) -> StepResult: ...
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
        self.optimizer = torch.optim.AdamW(param_groups(model, spec.weight_decay), lr=spec.lr)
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

    def step(self) -> StepResult:
        """Clip and step; a non-finite gradient norm skips the update."""
        params = [p for group in self.optimizer.param_groups for p in group["params"]]
        norm = float(torch.nn.utils.clip_grad_norm_(params, clip_bound(self.spec)))
        skipped = not math.isfinite(norm)
        if not skipped:
            self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        self.scheduler.step()
        return StepResult(norm, skipped)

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
        state = torch.load(path / "optimizer.pt", weights_only=True)  # tensors only: never code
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
        "gradient_clipping": spec.max_grad_norm,  # <= 0: no clipping, as clip_bound
        "zero_optimization": zero,
        "bf16": {"enabled": bf16},
        "steps_per_print": 1 << 30,
        "wall_clock_breakdown": False,
    }


def ensure_single_process_group() -> None:
    """A world of one rank for DeepSpeed unless a launcher set up a larger one.

    The group's store listens on 127.0.0.1 only, on a socket bound and listening
    before its port is known, so no other process can take the port in between.
    Inherited MASTER_* variables are ignored: they may come from a parent process
    that is itself a rank and still holds its port (a training run launched from a
    test, a tool or a notebook that trained).
    """
    os.environ.setdefault("DS_ACCELERATOR", "cpu" if not torch.cuda.is_available() else "cuda")
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 or torch.distributed.is_initialized():
        return
    import socket

    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    port = listener.getsockname()[1]
    store = torch.distributed.TCPStore(
        "127.0.0.1", port, 1, True, master_listen_fd=listener.detach()  # the store owns it now
    )
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK="0", LOCAL_RANK="0", WORLD_SIZE="1"
    )
    backend = "nccl" if torch.cuda.is_available() else "gloo"
    torch.distributed.init_process_group(backend, store=store, rank=0, world_size=1)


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
        optimizer = torch.optim.AdamW(param_groups(model, spec.weight_decay), lr=spec.lr)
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

    def step(self) -> StepResult:
        """DeepSpeed skips an update whose gradient norm is not finite (its overflow check,
        counted in ``engine.skipped_steps``) and then leaves the lr schedule behind: it is
        advanced here, as the torch backend does."""
        before = self.engine.skipped_steps
        self.engine.step()
        skipped = self.engine.skipped_steps > before
        if skipped:
            self.scheduler.step()
        norm = self.engine.get_global_grad_norm()
        return StepResult(float(norm) if norm is not None else float("nan"), skipped)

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
        """ZeRO-3's bf16 weight and gradient partitions and its gradient buckets to CPU
        memory while a colocated engine generates on this GPU (DeepSpeed's own offload).

        Those only: DeepSpeed 0.20 moves the optimizer state and the fp32 master
        weights for its own FusedAdam alone (it asserts on any other optimizer; the
        learner steps a client torch AdamW), so those stay. The weights are parked:
        whatever reads them (a forward, a sync, an export) must ``reload_states`` first.
        """
        from deepspeed.runtime.zero.offload_config import OffloadStateTypeEnum as State

        if self.zero_stage == 3:
            self.engine.offload_states(include=[State.lp_params, State.lp_grads, State.contiguous_grad_buffer])

    def reload_states(self) -> None:
        if self.zero_stage == 3:
            self.engine.reload_states()
