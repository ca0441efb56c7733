"""The learner worker: the policy (trained), the reference (frozen), the losses.

One implementation for both runtimes: locally it is one object, under Ray each
rank of the learner group holds one. Gradient accumulation is exact: every
micro-batch loss is normalised by the whole batch's counts.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from r2dist.algo import (
    chunked_entropy,
    chunked_logprobs,
    grpo_loss,
    sft_loss,
)
from r2dist.config import Config
from r2dist.models.batching import SequenceBatch, sequence_batch
from r2dist.models.loading import load_model, load_policy, load_processor
from r2dist.models.shared_prefix import SharedPrefixBatch, shared_prefix_batch, shared_prefix_logits
from r2dist.tracking import keys
from r2dist.workers.distributed import (
    all_finite,
    rows_or_dummy,
    saved_stage_step,
    sharded_reference,
    state_loadable,
    sum_over_ranks,
    zero3_model_context,
)
from r2dist.workers.learner_stats import GRPOStats, SFTStats, StepStats
from r2dist.workers.micro_batches import micro_batches
from r2dist.workers.precision import forward_precision, keep_head_float32
from r2dist.workers.sample_store import SampleStore
from r2dist.workers.train_engine import (
    DeepSpeedTrainEngine,
    OptimSpec,
    TorchTrainEngine,
    TrainEngine,
    deepspeed_config,
)

log = logging.getLogger(__name__)

# (rows of the step, loss weight: 0 for a dummy, the batch built on the CPU)
MicroBatch = tuple[list[int], float, SequenceBatch | SharedPrefixBatch]


def response_logits(model, micro: SequenceBatch | SharedPrefixBatch) -> torch.Tensor:
    """[N, R, V] logits predicting each response token, by the micro-batch's kind of forward."""
    if isinstance(micro, SharedPrefixBatch):
        return shared_prefix_logits(model, micro)
    return model(**micro.model_kwargs()).logits


@dataclass
class GRPOBatch:
    """N = prompts x G responses, prompt-major. ``response_ids[i]`` answers sample ``ids[i]``.

    ``behaviour_logprobs[i]``: the rollout engine's log p of each token of response i,
    given when the batch is stale (max_staleness > 0) for the decoupled objective.
    """

    split: str
    ids: list[str]
    response_ids: list[list[int]]
    behaviour_logprobs: list[list[float]] | None = None


@dataclass(frozen=True)
class LearnerSpec:
    """What a learner trains, as one value: the local runtime builds a Learner from it,
    the Ray runtime sends it to every rank of the learner group."""

    stage: str
    policy_path: str | Path
    splits: Mapping[str, str | Path]
    ref_path: str | Path | None = None  # the frozen KL reference (GRPO)


def build_train_engine(cfg: Config, model, spec: OptimSpec) -> TrainEngine:
    if cfg.learner.backend == "deepspeed":
        return DeepSpeedTrainEngine(
            model, spec, cfg.learner.zero_stage, cfg.model.dtype == "bfloat16", cfg.learner.offload_optimizer
        )
    return TorchTrainEngine(model, spec)


def stage_optim_spec(cfg: Config, stage: str) -> OptimSpec:
    if stage == "sft":
        s = cfg.sft
        micro = math.ceil(s.batch_size / s.micro_batch_size)
        total = s.schedule_steps or s.steps
        return OptimSpec(s.lr, s.weight_decay, s.max_grad_norm, s.schedule, s.warmup_steps, s.min_lr_ratio, total, micro)
    g = cfg.grpo
    rows = g.prompts_per_step * cfg.rollout.group_size
    micro = math.ceil(rows / g.micro_batch_size)
    total = g.steps * cfg.algorithm.num_iterations
    return OptimSpec(g.lr, g.weight_decay, g.max_grad_norm, g.schedule, g.warmup_steps, g.min_lr_ratio, total, micro)


class Learner:
    """Trains ``learns.policy_path`` for one stage; ``learns.ref_path`` is the frozen KL reference.

    As rank ``rank`` of ``world_size`` (the Ray learner group) it trains on its share
    of each batch's rows, with the whole batch's normalisers (``workers.distributed``).
    """

    def __init__(self, cfg: Config, learns: LearnerSpec, rank: int = 0, world_size: int = 1):
        self.cfg = cfg
        self.stage = stage = learns.stage
        policy_path, ref_path = learns.policy_path, learns.ref_path
        self.rank, self.world_size = rank, world_size
        processor = load_processor(policy_path, cfg.model)
        self.store = SampleStore(learns.splits, cfg.data, processor)
        self.pad_id = processor.pad_token_id
        self.spec = stage_optim_spec(cfg, stage)
        lc, bf16 = cfg.learner, cfg.model.dtype == "bfloat16"
        ds_config = deepspeed_config(self.spec, lc.zero_stage, bf16, lc.offload_optimizer)
        # Must stay alive while models load and train: ZeRO-3 over several ranks only.
        self._zero3 = zero3_model_context(ds_config, cfg.learner.backend, world_size)
        self.engine = build_train_engine(cfg, load_policy(policy_path, cfg.model), self.spec)
        self.reference = None
        if ref_path is not None and cfg.algorithm.kl_coef > 0:
            self.reference = load_model(ref_path, cfg.model).eval().requires_grad_(False)
            if self._zero3 is not None:
                self.reference = sharded_reference(self.reference, ds_config)
            else:
                self.reference.to(self.device)
        if lc.mixed_precision == "bfloat16":
            # The reference may be a ZeRO-3 inference engine around its model.
            for model in (self.engine.model, getattr(self.reference, "module", self.reference)):
                if model is not None:
                    keep_head_float32(model)
        self.skipped_steps = 0
        # A vLLM engine on this GPU generates while the learner waits: park the
        # ZeRO-3 partitions in CPU memory then (``after_sync``).
        self._parks = cfg.ray.colocate and cfg.rollout.engine == "vllm"
        self._parked = False
        self._peaks: dict[str, float] = {}
        self._step_batches: tuple[tuple, list[MicroBatch]] | None = None

    @property
    def device(self) -> torch.device:
        """Where the policy lives; every tensor the learner builds is put there."""
        return self.engine.device

    # ----------------------------------------------------------------- SFT

    def sft_step(self, split: str, ids: Sequence[str]) -> SFTStats:
        """One optimizer step of response-only cross-entropy over ``ids`` (this rank's rows)."""
        self._unpark()
        responses = self.store.sft_target_ids(split, ids)
        total_tokens = sum(len(r) for r in responses)  # the whole batch's, every rank
        loss_sum = 0.0
        sft = self.cfg.sft
        plan = self._micro_batches(split, ids, responses, sft.micro_batch_size, sft.micro_batch_tokens)
        for _, keep, micro in plan:
            micro = micro.to(self.device)
            logits = self._response_logits(self.engine, micro)
            logp = chunked_logprobs(logits, micro.response_ids, 1.0, self._chunk)
            loss = sft_loss(logp, micro.response_mask, global_num_tokens=total_tokens) * keep
            if not all_finite(loss, self.world_size):
                return SFTStats.of(self._skip_loss("sft", loss), tokens=total_tokens)
            # DeepSpeed averages gradients over ranks; each rank's loss is a share of the sum.
            self.engine.backward(loss * self.world_size)
            loss_sum += float(loss.detach())
        loss_sum = sum_over_ranks({"loss": loss_sum}, self.world_size)["loss"]
        step = self._step("sft")
        return SFTStats.of(step, loss=loss_sum, tokens=total_tokens, memory_gb=self._memory_peaks("sft"))

    # ----------------------------------------------------------------- GRPO

    @torch.no_grad()
    def logprobs(self, batch: GRPOBatch, reference: bool = False) -> list[torch.Tensor]:
        """Per response of this rank's rows, log p of each of its tokens under the policy
        (or the reference)."""
        model = self.reference if reference else self.engine
        if model is None:
            return []
        self._unpark()
        by_row: dict[int, torch.Tensor] = {}
        for rows, keep, micro in self._grpo_micro_batches(batch):
            micro = micro.to(self.device)
            logits = self._response_logits(model, micro)
            logp = chunked_logprobs(logits, micro.response_ids, self._temperature, self._chunk)
            if keep:
                # To the CPU: per-row log-probs travel between workers (Ray's object store).
                mask = micro.response_mask
                by_row.update((row, logp[i][mask[i]].cpu()) for i, row in enumerate(rows))
        self._peaks.update(self._memory_peaks("ref" if reference else "old"))
        return [by_row[row] for row in sorted(by_row)]  # this rank's rows, in row order

    def grpo_update(
        self,
        batch: GRPOBatch,
        old_logp: Sequence[torch.Tensor] | None,
        ref_logp: Sequence[torch.Tensor],
        advantages: torch.Tensor,
    ) -> GRPOStats:
        """``num_iterations`` optimizer steps on one rollout batch; stats of the last.

        ``old_logp`` and ``ref_logp`` hold every row of the batch; this rank trains on its own.
        ``old_logp`` None: the batch was sampled from the current weights and is used
        once (num_iterations 1), so the old log-probs are this forward's, detached —
        the same values a separate pass would give, one forward fewer (as TRL does).
        A skipped iteration skips its own step only: the schedule still advances
        num_iterations times per batch, as ``stage_optim_spec`` and resume count.
        """
        self._unpark()
        advantages = advantages.to(self.device)
        for _ in range(self.cfg.algorithm.num_iterations):
            stats = self._grpo_iteration(batch, old_logp, ref_logp, advantages)
        self._step_batches = None  # the batch is done: free its pixels
        peaks, self._peaks = {**self._peaks, **self._memory_peaks("update")}, {}
        return dataclasses.replace(stats, memory_gb=peaks)

    def _grpo_iteration(
        self,
        batch: GRPOBatch,
        old_logp: Sequence[torch.Tensor] | None,
        ref_logp: Sequence[torch.Tensor],
        advantages: torch.Tensor,
    ) -> GRPOStats:
        """One optimizer step (taken or skipped) over this rank's rows; token-weighted stats."""
        n = len(batch.ids)
        num_tokens = sum(len(r) for r in batch.response_ids)
        sums: dict[str, float] = {}
        for rows, keep, micro in self._grpo_micro_batches(batch):
            micro = micro.to(self.device)
            mask = micro.response_mask
            logits = self._response_logits(self.engine, micro)
            logp = chunked_logprobs(logits, micro.response_ids, self._temperature, self._chunk)
            old = logp.detach() if old_logp is None else _scatter([old_logp[i] for i in rows], mask)
            ref = _scatter([ref_logp[i] for i in rows], mask) if ref_logp else None
            behaviour = _behaviour(batch, rows, mask)
            loss, parts = grpo_loss(
                logp, old, ref, advantages[rows], mask, self.cfg.algorithm,
                norm_length=self._norm_length(), global_num_seqs=n, global_num_tokens=num_tokens,
                behaviour_logp=behaviour,
            )
            loss = loss * keep
            if not all_finite(loss, self.world_size):
                return GRPOStats.of(self._skip_loss("grpo", loss))
            self.engine.backward(loss * self.world_size)
            weight = keep * int(mask.sum()) / max(num_tokens, 1)
            entropy = chunked_entropy(logits, self._temperature, self._chunk)[mask].mean()
            parts = {**parts, "entropy": entropy}
            for key, value in parts.items():
                sums[key] = sums.get(key, 0.0) + float(value) * weight
            sums["loss"] = sums.get("loss", 0.0) + float(loss.detach())
        sums = sum_over_ranks(sums, self.world_size)
        return GRPOStats.of(self._step("grpo"), **sums)

    def _grpo_micro_batches(self, batch: GRPOBatch) -> list[MicroBatch]:
        """The step's micro-batches, built once and reused by the reference, old-log-prob
        and every update pass of the same batch (under Ray each call receives its own
        copy of the batch, so it is recognised by value); ``grpo_update`` drops them."""
        key = (batch.split, batch.ids, batch.response_ids)
        if self._step_batches is None or self._step_batches[0] != key:
            g = self.cfg.grpo
            if self.cfg.learner.prefix_sharing:
                plan = self._group_micro_batches(batch, g.micro_batch_size)
            else:
                plan = self._micro_batches(
                    batch.split, batch.ids, batch.response_ids, g.micro_batch_size, g.micro_batch_tokens
                )
            self._step_batches = (key, plan)
        return self._step_batches[1]

    def _group_micro_batches(self, batch: GRPOBatch, rows: int) -> list[MicroBatch]:
        """This rank's shared-prefix micro-batches: whole groups (the rows of one prompt,
        consecutive in a prompt-major batch), ``rows // G`` groups a forward, planned over
        groups as ``_micro_batches`` plans over rows."""
        groups: list[list[int]] = []
        for row, sample_id in enumerate(batch.ids):
            if groups and batch.ids[groups[-1][0]] == sample_id:
                groups[-1].append(row)
            else:
                groups.append([row])
        per_forward = max(1, rows // max(len(g) for g in groups))
        prompts = self.store.encode(batch.split, [batch.ids[g[0]] for g in groups])
        lengths = [len(prompts[k].input_ids) + sum(len(batch.response_ids[r]) for r in g) for k, g in enumerate(groups)]
        out = []
        for plan_groups in micro_batches(lengths, self.rank, self.world_size, per_forward):
            picked, keep = rows_or_dummy(plan_groups)
            row_prompt = [k for k, group in enumerate(picked) for _ in groups[group]]
            own_rows = [r for group in picked for r in groups[group]]
            micro = shared_prefix_batch(
                [prompts[g] for g in picked], row_prompt, [batch.response_ids[r] for r in own_rows], self.pad_id
            )
            out.append((own_rows, keep, micro))
        return out

    def _micro_batches(
        self,
        split: str,
        ids: Sequence[str],
        responses: Sequence[Sequence[int]],
        rows: int,
        tokens: int,
    ) -> list[MicroBatch]:
        """This rank's micro-batches of a step: (rows, loss weight, batch on the CPU).

        Every rank encodes the whole step's prompts: the plan needs every row's
        length (``r2dist.workers.micro_batches``); the store caches each prompt.
        """
        prompts = self.store.encode(split, ids)
        lengths = [len(p.input_ids) + len(r) for p, r in zip(prompts, responses, strict=True)]
        out = []
        for plan_rows in micro_batches(lengths, self.rank, self.world_size, rows, tokens):
            picked, keep = rows_or_dummy(plan_rows)
            micro = sequence_batch([prompts[i] for i in picked], [responses[i] for i in picked], self.pad_id)
            out.append((picked, keep, micro))
        return out

    def _response_logits(self, model, micro: SequenceBatch | SharedPrefixBatch) -> torch.Tensor:
        """``response_logits`` at the learner's ``mixed_precision`` (policy and reference alike)."""
        with forward_precision(self.cfg.learner.mixed_precision, self.device):
            return response_logits(model, micro)

    @property
    def _temperature(self) -> float:
        """The sampling temperature: every log-prob the loss and the KL read, and the
        entropy, are of softmax(logits / T), the distribution responses came from."""
        return self.cfg.rollout.temperature

    @property
    def _chunk(self) -> int:
        return self.cfg.learner.logprob_chunk

    def _norm_length(self) -> int:
        return self.cfg.algorithm.norm_length or self.cfg.rollout.max_new_tokens

    def _step(self, stage: str) -> StepStats:
        """The optimizer step; one the engine skipped (a non-finite gradient norm) is counted."""
        lr = self.engine.current_lr()
        result = self.engine.step()
        if result.skipped:
            self._count_skip(stage, f"non-finite gradient norm ({result.grad_norm})")
        return StepStats(lr, result.grad_norm, result.skipped)

    def _skip_loss(self, stage: str, loss: torch.Tensor) -> StepStats:
        """Skip this step before its update: a non-finite loss (on any rank)."""
        lr = self.engine.current_lr()
        self.engine.skip_step()
        self._count_skip(stage, f"non-finite loss ({float(loss)})")
        return StepStats(lr, skipped=True)

    def _count_skip(self, stage: str, why: str) -> None:
        log.warning("%s: %s; skipping this optimizer step", stage, why)
        self.skipped_steps += 1

    # ----------------------------------------------------------------- device memory

    def before_sync(self) -> None:
        """The parked weights back (a sync retried after a rollout worker's restart
        follows the previous sync's ``after_sync``), and cached blocks returned to the
        driver before the sync allocates its buffers."""
        self._unpark()
        if torch.cuda.is_available():
            torch.cuda.empty_cache()

    def after_sync(self) -> None:
        """Colocated with vLLM: the ZeRO-3 partitions DeepSpeed can park to CPU memory
        while the engine generates (``TrainEngine.offload_states``); every later call
        that reads the weights reloads them first (``_unpark``)."""
        if self._parks and not self._parked:
            self.engine.offload_states()
            self._parked = True
            torch.cuda.empty_cache()

    def _unpark(self) -> None:
        if self._parked:
            self.engine.reload_states()
            self._parked = False

    def _memory_peaks(self, phase: str) -> dict[str, float]:
        """``perf/max_memory_{allocated,reserved}_gb/<phase>`` since the last phase (GPU only)."""
        if not torch.cuda.is_available():
            return {}
        gib = 2**30
        out = {
            keys.of_phase(keys.PERF_MAX_MEMORY_ALLOCATED_GB, phase): torch.cuda.max_memory_allocated() / gib,
            keys.of_phase(keys.PERF_MAX_MEMORY_RESERVED_GB, phase): torch.cuda.max_memory_reserved() / gib,
        }
        torch.cuda.reset_peak_memory_stats()
        if phase != "sft":
            torch.cuda.empty_cache()  # the phase is over: let the next one (or vLLM) have it
        return out

    # ----------------------------------------------------------------- weights and state

    def full_state_dict(self) -> dict[str, torch.Tensor]:
        """Consolidated weights on rank 0 (``{}`` on the others under ZeRO-3), for
        export and for an in-process rollout engine."""
        self._unpark()
        return self.engine.full_state_dict()

    def sync_source(self) -> dict[str, torch.Tensor]:
        """What the controller hands ``load_weights`` of the rollout (``grpo_step``'s sync):
        in one process, the tensors themselves (``LearnerGroup.sync_source`` is a handle)."""
        return self.full_state_dict()

    def export(self, path: Path) -> None:
        """The HF model + processor, reloadable with ``from_pretrained``; rank 0 writes."""
        weights = self.full_state_dict()  # collective under ZeRO-3: every rank joins, rank 0 holds
        if self.rank != 0:
            return
        path.mkdir(parents=True, exist_ok=True)
        self.engine.model.save_pretrained(str(path), state_dict=weights)
        self.store.processor.save_pretrained(path)

    def save(self, path: Path) -> None:
        """A checkpoint: the exported model plus the optimizer and scheduler state."""
        self.export(path)  # unparks: the optimizer's checkpoint reads the partitions too
        self.engine.save_state(path)

    def load_state(self, path: Path) -> None:
        """The optimizer and schedule of checkpoint ``path`` (this learner was built from its
        weights). Saved by another backend or rank count: the optimizer starts afresh and
        only the lr schedule is moved on to the checkpoint's step."""
        if state_loadable(path, self.cfg.learner.backend, self.world_size):
            self.engine.load_state(path)
            return
        per_step = self.cfg.algorithm.num_iterations if self.stage == "grpo" else 1
        for _ in range(saved_stage_step(path) * per_step):
            self.engine.scheduler.step()


def _behaviour(batch: GRPOBatch, rows: list[int], mask: torch.Tensor) -> torch.Tensor | None:
    """The engine's log-probs of ``rows`` in the [N, R] response layout, if the batch has them."""
    if batch.behaviour_logprobs is None:
        return None
    return _scatter([torch.tensor(batch.behaviour_logprobs[i]) for i in rows], mask)


def _scatter(values: Sequence[torch.Tensor], mask: torch.Tensor) -> torch.Tensor:
    """Place per-response token values back into the [N, R] response layout (on the
    mask's device: the learner's)."""
    out = torch.zeros(mask.shape, dtype=torch.float32, device=mask.device)
    out[mask] = torch.cat(list(values)).to(mask.device, torch.float32)
    return out
