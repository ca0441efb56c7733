"""What a learner rank needs to train on its share of a batch (ZeRO-3 data parallelism).

Every rank receives the whole batch (ids and token lists, not images) and
trains on its own contiguous rows (``r2dist.workers.micro_batches`` plans
them), so the loss normalisers (sequences, tokens) are the whole batch's on
every rank by construction. Under ZeRO-3 every forward gathers parameters
collectively, so all ranks must run the same number of forwards through the
same modules: a rank with fewer micro-batches runs zero-weighted dummy
forwards on row 0 of the batch. Every prompt carries its image (the
processor requires one), so a dummy forward also runs the vision tower, and no
rank ever skips it.

With one rank every function here is the identity of the single-process path.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import torch

log = logging.getLogger(__name__)

def shard(n: int, rank: int, world: int) -> slice:
    """Rank ``rank``'s contiguous rows of ``n``; shares differ by at most one row."""
    base, extra = divmod(n, world)
    start = rank * base + min(rank, extra)
    return slice(start, start + base + (rank < extra))


def rows_or_dummy(rows: list[int]) -> tuple[list[int], float]:
    """(rows to forward, loss weight): an empty micro-batch forwards row 0 with weight 0."""
    return ([0], 0.0) if not rows else (rows, 1.0)


def _device() -> torch.device:
    backend = torch.distributed.get_backend()
    return (
        torch.device("cuda", torch.cuda.current_device())
        if backend == "nccl"
        else torch.device("cpu")
    )


def all_finite(loss: torch.Tensor, world: int) -> bool:
    """Whether the loss is finite on every rank: all ranks must agree to skip a step."""
    finite = bool(torch.isfinite(loss))
    if world == 1:
        return finite
    flag = torch.tensor([float(finite)], device=_device())
    torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MIN)
    return bool(flag.item() > 0)


def sum_over_ranks(values: dict[str, float], world: int) -> dict[str, float]:
    """Sum of additive statistics (loss parts weighted by the global token share)."""
    if world == 1 or not values:
        return values
    keys = sorted(values)
    buf = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=_device())
    torch.distributed.all_reduce(buf)
    return dict(zip(keys, buf.tolist(), strict=True))


def zero3_model_context(ds_config: dict, backend: str, world: int):
    """A live ``HfDeepSpeedConfig`` (keep the returned object) for ZeRO-3 over several
    ranks: ``from_pretrained`` then loads each rank's shard only, never the whole model."""
    if world == 1 or backend != "deepspeed" or ds_config["zero_optimization"]["stage"] != 3:
        return None
    from transformers.integrations import HfDeepSpeedConfig

    return HfDeepSpeedConfig(ds_config)


def sharded_reference(model, ds_config: dict):
    """The frozen reference under a ZeRO-3 inference engine: it was loaded partitioned
    (under the live HfDeepSpeedConfig), and the engine gathers its shards per forward."""
    import deepspeed

    config = {
        "train_micro_batch_size_per_gpu": 1,
        "zero_optimization": {"stage": 3},
        "bf16": ds_config["bf16"],
        "steps_per_print": 1 << 30,
    }
    engine, *_ = deepspeed.initialize(model=model, config=config)
    engine.eval()  # DeepSpeedEngine.train() returns None, so eval() cannot be chained
    return engine


def saved_state_ranks(path: Path) -> tuple[str, int] | None:
    """(backend, ranks) of the optimizer state in checkpoint ``path``; None if it has none."""
    ds = path / "deepspeed" / "state"
    if ds.is_dir():
        ranks = len(list(ds.glob("*zero_pp_rank_*_optim_states.pt")))
        return "deepspeed", max(ranks, 1)
    if (path / "optimizer.pt").exists():
        return "torch", 1
    return None


def state_loadable(path: Path, backend: str, world: int) -> bool:
    """Optimizer state carries over only when saved by the same backend and rank count;
    the weights always carry over (they are the checkpoint's HF model)."""
    saved = saved_state_ranks(path)
    if saved == (backend, world):
        return True
    log.warning(
        "checkpoint %s holds optimizer state of %s; this learner is %s x %d ranks: "
        "loading the weights only, the optimizer state starts afresh",
        path,
        f"{saved[0]} x {saved[1]} ranks" if saved else "nothing",
        backend,
        world,
    )
    return False


def saved_stage_step(path: Path) -> int:
    """Optimizer steps done in the checkpoint's stage (for the lr schedule)."""
    return int(json.loads((path / "trainer_state.json").read_text())["stage_step"])
