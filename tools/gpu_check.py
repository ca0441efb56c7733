"""The GPU check of issue 6: vLLM rollouts, one learner step, a weight sync, agreement.

On a GPU node, after ``pip install -e ".[gpu]"`` (docs/gpu.md)::

    python tools/gpu_check.py [--out DIR] [--transport auto|ipc|nccl] [--tol 0.05]

1. builds a small random-weight Qwen2.5-VL (the tiny model, scaled up) and a
   synthetic dataset, in ``--out``;
2. vLLM samples G responses for P prompts with their images (tokens/s);
3. vLLM's teacher-forced log-probs of those responses match the learner's;
4. one GRPO step of the learner (torch backend, model on CUDA) moves them;
5. the new weights go into vLLM: CUDA IPC on one GPU (the colocated path), NCCL
   broadcast with vLLM on a second GPU when there is one (sync GB/s);
6. vLLM's log-probs now match the learner's new ones, and a stale sync is refused.

Prints one JSON object; exit 0 when every check passes, 1 when one fails, 2 when
CUDA or vLLM is missing. Gives up after ``--timeout`` seconds (a hung collective).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import socket
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import torch

# The tiny model of local mode, scaled so attention heads are 64 wide (vLLM kernels).
OVERRIDES = [
    "model.tiny.hidden_size=512",
    "model.tiny.num_layers=4",
    "model.tiny.num_heads=8",
    "model.tiny.num_kv_heads=4",
    "model.tiny.intermediate_size=1408",
    "model.tiny.vision_hidden_size=256",
    "model.tiny.vision_heads=4",
    "model.dtype=bfloat16",
    "data.synthetic_train=16",
    "data.synthetic_eval=8",
    "rollout.engine=vllm",
    "rollout.sleep_when_idle=true",
    "rollout.gpu_memory_utilization=0.3",
    "rollout.max_new_tokens=128",
    "rollout.group_size=4",
    "grpo.prompts_per_step=8",
    "grpo.micro_batch_size=16",
    "grpo.schedule=constant",
    "grpo.lr=0.01",  # one step must move log-probs far beyond the tolerance
    "algorithm.kl_coef=0",
    "learner.backend=torch",
]


def missing_stack() -> str | None:
    if not torch.cuda.is_available():
        return "needs CUDA (torch sees no GPU); run it on a GPU node (docs/gpu.md)"
    if importlib.util.find_spec("vllm") is None:
        return "needs vLLM: pip install -e '.[gpu]' (docs/gpu.md)"
    return None


class OnCuda:
    """A learner TrainEngine whose model runs on CUDA while the learner's math stays on the CPU.

    The Learner builds its batches on the CPU; inputs go in, logits come out
    (``.cpu()`` is differentiable, so backward reaches the CUDA weights).
    """

    def __init__(self, engine, device: torch.device):
        self._engine = engine
        self._device = device
        engine.model.to(device)  # parameters keep their identity: the optimizer still holds them

    def __call__(self, **kwargs):
        out = self._engine(**{k: v.to(self._device) for k, v in kwargs.items()})
        out.logits = out.logits.cpu()
        return out

    def __getattr__(self, name):
        return getattr(self._engine, name)


class Call(threading.Thread):
    """Run a blocking call beside another (both ends of a collective)."""

    def __init__(self, fn, *args):
        super().__init__(daemon=True)
        self.fn, self.args, self.result, self.error = fn, args, None, None
        self.start()

    def run(self) -> None:
        try:
            self.result = self.fn(*self.args)
        except BaseException as exc:  # reported by wait()
            self.error = exc

    def wait(self, timeout: float = 300):
        self.join(timeout)
        if self.is_alive():
            raise TimeoutError(f"{self.fn.__name__} did not return in {timeout} s")
        if self.error is not None:
            raise self.error
        return self.result


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def visible_devices(which: str | None):
    """CUDA_VISIBLE_DEVICES for the processes vLLM starts inside the block."""
    old = os.environ.get("CUDA_VISIBLE_DEVICES")
    if which is not None:
        os.environ["CUDA_VISIBLE_DEVICES"] = which
    try:
        yield
    finally:
        if which is not None:
            if old is None:
                os.environ.pop("CUDA_VISIBLE_DEVICES", None)
            else:
                os.environ["CUDA_VISIBLE_DEVICES"] = old


def second_gpu() -> str:
    listed = os.environ.get("CUDA_VISIBLE_DEVICES")
    return listed.split(",")[1].strip() if listed else "1"


def mean_abs(a: list, b: list) -> tuple[float, float]:
    x = torch.cat([torch.as_tensor(v, dtype=torch.float32) for v in a])
    y = torch.cat([torch.as_tensor(v, dtype=torch.float32) for v in b])
    d = (x - y).abs()
    return float(d.mean()), float(d.max())


class Steps:
    """Times each step; the watchdog names the step it gave up in."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.current = "start"

    @contextmanager
    def __call__(self, name: str):
        self.current = name
        t0 = time.perf_counter()
        yield
        self.seconds[name] = round(time.perf_counter() - t0, 3)


def sync_nccl(engine, model, bucket_mb: float, state: dict) -> int:
    """The split layout's sync: the Ray learner's own ``push_weights`` into vLLM's workers."""
    from r2dist.runtime.weight_sync import SyncGroup, sync_plan

    port, world = free_port(), 1 + engine.tensor_parallel_size
    joining = Call(engine.init_weight_group, "127.0.0.1", port, 1, world)
    state["group"] = SyncGroup("127.0.0.1", port, 0, world, "nccl", 300.0)
    joining.wait()
    state["plan"] = sync_plan(model, bucket_mb)
    return send_and_receive(engine, model, state, version=1)


def send_and_receive(engine, model, state: dict, version: int) -> int:
    from r2dist.runtime.weight_sync import push_weights

    receiving = Call(engine.receive_weights, state["plan"], version)
    push_weights(model, state["plan"], version, state["group"])
    return receiving.wait()


def stale_sync_refused(engine, weights, model, transport: str, state: dict) -> bool:
    """A second sync of version 1 must be refused by the vLLM worker (and first by the engine).

    Over NCCL the worker drains the sync before refusing it, so the sender returns.
    """
    from r2dist.rollout.vllm_sync import ipc_handles

    if transport == "nccl":
        attempts = [lambda: send_and_receive(engine, model, state, version=1)]
    else:
        handles = ipc_handles(weights)
        attempts = [
            lambda: engine.load_weights(weights, version=1),
            lambda: engine.llm.collective_rpc("load_ipc_weights", args=(handles, 1, True)),
        ]
    for attempt in attempts:
        try:
            attempt()
            return False
        except Exception as exc:  # WeightVersionError here, a wrapped one from the worker
            if "refused weights of version 1" not in str(exc):
                raise
    return True


def build(args: argparse.Namespace, steps: Steps, transport: str):
    """The check's config, prompts, learner (on CUDA) and vLLM engine."""
    from r2dist.models.loading import load_processor
    from r2dist.recipes import load_config
    from r2dist.rollout.vllm_engine import VLLMRolloutEngine
    from r2dist.train.prepare import prepare_data, prepare_model
    from r2dist.workers.learner import Learner
    from r2dist.workers.sample_store import SampleStore

    out = Path(args.out)
    cfg = load_config("local", [*OVERRIDES, f"output_dir={out}", f"data.cache_dir={out / 'data'}"])
    with steps("build_model_and_data_s"):
        splits = prepare_data(cfg)
        model_dir = Path(prepare_model(cfg, splits, out))
        processor = load_processor(model_dir, cfg.model)
        ids = SampleStore(splits, cfg.data, processor).ids("train")[: cfg.grpo.prompts_per_step]
    with steps("learner_start_s"):
        learner = Learner(cfg, "grpo", model_dir, splits)
        learner.engine = OnCuda(learner.engine, torch.device("cuda", 0))
    with steps("vllm_start_s"), visible_devices(second_gpu() if transport == "nccl" else None):
        engine = VLLMRolloutEngine(cfg, model_dir, processor, enforce_eager=args.eager)
    return cfg, ids, learner, engine


def exercise(cfg, ids, learner, engine, transport: str, steps: Steps) -> dict:
    """Generate, compare, train, sync, compare again: the raw figures."""
    from r2dist.rollout.base import SamplingParams
    from r2dist.workers.learner import GRPOBatch

    G = cfg.rollout.group_size
    prompts = learner.store.encode("train", ids)
    with steps("generate_s"):
        params = SamplingParams(1.0, 1.0, cfg.rollout.max_new_tokens, False, seed=0)
        groups = engine.generate(prompts, G, params)
    responses = [g.token_ids for group in groups for g in group]
    rows = [p for p in prompts for _ in range(G)]
    batch = GRPOBatch("train", [i for i in ids for _ in range(G)], responses)
    with steps("score_before_s"):
        learner_before = learner.logprobs(batch)
        vllm_before = engine.score(rows, responses)
    with steps("learner_step_s"):
        advantages = torch.tensor([1.0 if j % 2 == 0 else -1.0 for j in range(len(responses))])
        stats = learner.grpo_update(batch, learner_before, [], advantages)
        learner_after = learner.logprobs(batch)
        vllm_stale = engine.score(rows, responses)
    weights, model = learner.weights(), learner.engine.model
    state: dict = {}
    engine.sleep()  # the colocated order: the learner trained while vLLM slept
    with steps("sync_s"):
        if transport == "nccl":
            nbytes = sync_nccl(engine, model, cfg.ray.sync_bucket_mb, state)
        else:
            nbytes = engine.load_weights(weights, version=1)
    with steps("score_after_s"):
        vllm_after = engine.score(rows, responses)
    with steps("stale_sync_s"):
        refused = stale_sync_refused(engine, weights, model, transport, state)
    return {
        "prompts": len(prompts),
        "generated_tokens": sum(len(r) for r in responses),
        "sync_bytes": nbytes,
        "learner_step": {k: float(v) for k, v in stats.items()},
        "logp": (learner_before, vllm_before, learner_after, vllm_stale, vllm_after),
        "stale_sync_refused": refused,
    }


def report(raw: dict, tol: float, transport: str, steps: Steps, group_size: int) -> dict:
    import vllm

    learner_before, vllm_before, learner_after, vllm_stale, vllm_after = raw.pop("logp")
    same, same_max = mean_abs(vllm_before, learner_before)
    moved, _ = mean_abs(learner_after, learner_before)
    stale, _ = mean_abs(vllm_stale, learner_after)
    synced, synced_max = mean_abs(vllm_after, learner_after)
    checks = {
        "same_weights_agree": same <= tol,
        "update_moves_logprobs": moved >= 4 * tol,
        "stale_engine_differs": stale > tol,
        "synced_weights_agree": synced <= tol,
        "stale_sync_refused": raw.pop("stale_sync_refused"),
    }
    return {
        "passed": all(checks.values()),
        "checks": checks,
        "transport": transport,
        "device": torch.cuda.get_device_name(0),
        "vllm": vllm.__version__,
        "torch": torch.__version__,
        "group_size": group_size,
        **raw,
        "tokens_per_s": round(raw["generated_tokens"] / steps.seconds["generate_s"], 1),
        "sync_gb_per_s": round(raw["sync_bytes"] / steps.seconds["sync_s"] / 1e9, 3),
        "logprob_abs_diff": {
            "tolerance": tol,
            "same_weights_mean": same,
            "same_weights_max": same_max,
            "learner_step_mean": moved,
            "stale_engine_mean": stale,
            "synced_mean": synced,
            "synced_max": synced_max,
        },
        "seconds": steps.seconds,
    }


def run(args: argparse.Namespace, steps: Steps) -> dict:
    transport = args.transport
    if transport == "auto":
        transport = "nccl" if torch.cuda.device_count() > 1 else "ipc"
    cfg, ids, learner, engine = build(args, steps, transport)
    raw = exercise(cfg, ids, learner, engine, transport, steps)
    return report(raw, args.tol, transport, steps, cfg.rollout.group_size)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="work directory (default: a new temporary one)")
    parser.add_argument("--transport", choices=("auto", "ipc", "nccl"), default="auto")
    parser.add_argument("--tol", type=float, default=0.05, help="mean |logp_vllm - logp_learner|")
    parser.add_argument("--eager", action="store_true", help="no CUDA graphs (faster start)")
    parser.add_argument(
        "--timeout", type=float, default=570.0, help="give up after this many seconds"
    )
    args = parser.parse_args(argv)
    problem = missing_stack()
    if problem:
        print(f"gpu_check: {problem}", file=sys.stderr)
        return 2
    if args.transport == "nccl" and torch.cuda.device_count() < 2:
        print(
            "gpu_check: --transport nccl needs two GPUs (NCCL cannot put two ranks on one)",
            file=sys.stderr,
        )
        return 2
    args.out = args.out or tempfile.mkdtemp(prefix="r2dist-gpu-check-")
    os.environ.setdefault("VLLM_WORKER_MULTIPROC_METHOD", "spawn")  # CUDA is up before vLLM starts
    steps = Steps()
    start = time.perf_counter()

    def give_up() -> None:
        print(
            f"gpu_check: gave up after {args.timeout:.0f} s in step {steps.current}",
            file=sys.stderr,
            flush=True,
        )
        os._exit(1)

    watchdog = threading.Timer(args.timeout, give_up)
    watchdog.daemon = True
    watchdog.start()
    result = run(args, steps)
    watchdog.cancel()
    result["total_s"] = round(time.perf_counter() - start, 1)
    text = json.dumps(result, indent=1)
    Path(args.out, "gpu_check.json").write_text(text + "\n")
    print(text)
    if not result["passed"]:
        failed = ", ".join(k for k, ok in result["checks"].items() if not ok)
        print(f"gpu_check: failed: {failed}", file=sys.stderr)
    return 0 if result["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
