"""The one typed schema of every recipe, with every default in one place.

Recipes in ``recipes/`` list only what they change; ``r2dist.recipes`` merges
them over these defaults with omegaconf, so an unknown key or a wrong type is
an error that names the key.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from r2dist.driving.vehicle import WHEELBASE


@dataclass
class DataConfig:
    """Where samples come from and how prompts are written."""

    # "synthetic": generate train/eval sets into cache_dir (cached by content);
    # "disk": read train_path / eval_path (dataset directories, see README).
    source: str = "synthetic"
    train_path: str = ""
    eval_path: str = ""
    cache_dir: str = "~/.cache/r2dist/data"
    synthetic_train: int = 2000
    synthetic_eval: int = 200
    synthetic_seed: int = 0
    image_size: int = 112
    # CoT written for SFT when a sample has none: full | brief | no_structure |
    # no_reflection | brief_no_structure | brief_no_reflection (the brief chain without
    # its step labels, or without its check step) | none (answer only).
    cot_style: str = "full"
    decimals: int = 2  # digits after the point in prompts and answers
    # Prompt text: "paper" follows the authors' prompts; "brief" is a short form
    # for the tiny local model.
    prompt_style: str = "paper"
    # Add a one-line text summary of the image cues (light, lead gap) to the
    # prompt: for tiny models whose vision tower cannot learn them in minutes.
    scene_hints: bool = False


@dataclass
class TinyModelConfig:
    """A random-weight Qwen2.5-VL small enough to train on 2 CPUs."""

    hidden_size: int = 128
    num_layers: int = 4
    num_heads: int = 4
    num_kv_heads: int = 2
    intermediate_size: int = 512
    vision_hidden_size: int = 64
    vision_depth: int = 2
    vision_heads: int = 4
    vocab_size: int = 512  # the locally trained tokenizer's target size


@dataclass
class ModelConfig:
    """The policy: an HF id or path, or "tiny" for the local random model."""

    name_or_path: str = "tiny"
    tiny: TinyModelConfig = field(default_factory=TinyModelConfig)
    dtype: str = "float32"  # float32 | bfloat16
    min_pixels: int = 3136
    max_pixels: int = 401408
    attn_implementation: str = "sdpa"  # sdpa_gqa on CPU: r2dist.models.attention
    gradient_checkpointing: bool = False
    freeze_vision: bool = False  # the vision tower and its merger get no gradient


@dataclass
class RolloutConfig:
    """Generation: engine, group size and sampling."""

    engine: str = "hf"  # hf | vllm
    num_workers: int = 1
    group_size: int = 6  # G
    temperature: float = 1.0
    top_p: float = 1.0
    max_new_tokens: int = 4096
    tensor_parallel_size: int = 1
    gpu_memory_utilization: float = 0.5
    sleep_when_idle: bool = False  # vLLM sleep/wake when colocated


@dataclass
class RewardConfig:
    """Physics-grounded accuracy reward + format reward (docs/method.md §4)."""

    # Weight of each accuracy term in the penalty, by name (pos, ste, vel, tem; see
    # r2dist.rewards.terms, where each term has its default weight): list only the terms
    # you change; 0 turns a term off (it is still logged). ``reward.weights.tem=0``.
    weights: dict[str, float] = field(default_factory=dict)
    use_format: bool = True  # add the format reward (0/1) to r_acc; not a weight: outside P
    transform: str = "inv"  # inv: 1/(1+P) | exp: exp(-P) | neg: -P
    neg_floor: float = -100.0  # r_acc of an unparseable answer under "neg"
    steering: str = "heading"  # heading | bicycle
    wheelbase: float = WHEELBASE  # metres, for the bicycle steering and feasibility
    heading_eps: float = 0.05  # metres: shorter segments carry the previous heading
    # "module:function" of a user reward (see r2dist.rewards.loader); empty = built-in.
    custom: str = ""
    num_workers: int = 1
    timeout_s: float = 30.0


@dataclass
class AlgorithmConfig:
    """GRPO math (docs/method.md §3)."""

    advantage_std: str = "sample"  # sample | population | none
    kl_estimator: str = "k3"  # k3 | k1 | k2
    kl_coef: float = 0.04  # beta
    kl_clamp: float = 10.0
    clip_eps_low: float = 0.2
    clip_eps_high: float = 0.2
    loss_agg: str = "seq-mean-token-mean"  # | token-mean | seq-mean-token-sum-norm
    num_iterations: int = 1
    norm_length: int = 0  # for seq-mean-token-sum-norm; 0 = rollout.max_new_tokens
    # Asynchronous actor-learner (docs/ray.md): rollouts for up to this many steps
    # ahead are sampled while the learner trains; 0 = the synchronous step.
    max_staleness: int = 0
    # Cap of the behaviour importance weight pi_prox / pi_behaviour of a stale token
    # (docs/method.md §3, "Stale batches"); 0 = no cap.
    behaviour_weight_cap: float = 0.0


@dataclass
class SFTConfig:
    """Stage 1: supervised fine-tuning on the CoT data."""

    steps: int = 100
    batch_size: int = 8  # samples per optimizer step (micro_batch x accumulation)
    micro_batch_size: int = 8
    # > 0: micro-batches packed by length up to this many padded tokens each,
    # instead of micro_batch_size rows (0 = off).
    micro_batch_tokens: int = 0
    lr: float = 1e-5
    min_lr_ratio: float = 0.1
    warmup_steps: int = 0
    schedule: str = "cosine"  # cosine | constant | linear
    # Steps the schedule decays over (0 = steps); later steps stay at the floor. A run
    # resumed from another run's checkpoint with more steps keeps that run's schedule
    # (its lr at the end) when this is that run's length.
    schedule_steps: int = 0
    weight_decay: float = 0.0  # AdamW; never on biases and norm weights
    max_grad_norm: float = 1.0  # 0 = no clipping


@dataclass
class GRPOConfig:
    """Stage 2: the GRPO loop's schedule."""

    steps: int = 750
    prompts_per_step: int = 8  # total accumulated batch of prompts
    micro_batch_size: int = 12  # responses per learner forward
    # > 0: micro-batches packed by length up to this many padded tokens each,
    # instead of micro_batch_size rows (0 = off).
    micro_batch_tokens: int = 0
    lr: float = 5e-7
    min_lr_ratio: float = 0.0
    warmup_steps: int = 0
    schedule: str = "cosine"
    weight_decay: float = 0.01  # AdamW; never on biases and norm weights
    max_grad_norm: float = 5.0  # 0 = no clipping
    log_samples_every: int = 10  # wandb table of sampled responses


@dataclass
class LearnerConfig:
    """The training engine."""

    backend: str = "deepspeed"  # deepspeed | torch
    zero_stage: int = 3
    num_ranks: int = 1
    offload_optimizer: bool = False
    # Response positions per chunk of the float32 log-prob and entropy computation.
    logprob_chunk: int = 2048
    # GRPO passes run each prompt once for its G responses (r2dist.models.shared_prefix);
    # micro-batches are then grpo.micro_batch_size // G whole groups.
    prefix_sharing: bool = False
    # none | bfloat16: the learner's forwards under torch.autocast over float32 weights
    # (mixed precision, r2dist.workers.precision); model.dtype=bfloat16 is the other way.
    mixed_precision: str = "none"


@dataclass
class EvalConfig:
    """Held-out evaluation before and after each stage."""

    enabled: bool = True
    # Evaluate the start model too (a sweep's GRPO variants share one SFT model, whose
    # evaluation its own run has already written, so they turn this off).
    base: bool = True
    # 0 = the whole eval split; N > 0 = a random subset of N drawn with subset_seed
    # (size and seed go into metrics.json).
    num_samples: int = 0
    subset_seed: int = 0
    protocols: list[str] = field(default_factory=lambda: ["stp3", "uniad", "autodrive_r2"])
    max_new_tokens: int = 4096
    batch_size: int = 16
    every_n_steps: int = 0  # 0 = only at stage boundaries; N: also every N steps of SFT and of GRPO
    num_plots: int = 4


@dataclass
class LoggingConfig:
    """Console, metrics.jsonl and wandb."""

    wandb: bool = True
    wandb_mode: str = "offline"  # offline | online | disabled
    project: str = "r2dist"
    run_name: str = ""
    log_every: int = 1
    progress: bool = True


@dataclass
class CheckpointConfig:
    """Checkpoints under OUTPUT_DIR/checkpoints/step_N."""

    every_n_steps: int = 50
    keep_last: int = 2


@dataclass
class RayConfig:
    """Placement under runtime=ray (see docs/ray.md)."""

    address: str = "auto"
    # Logical CPUs reserved per actor. A GRPO step runs its phases one after
    # another, so rollout and reward need less than the learner; these defaults
    # fit the smoke recipe (1 learner, 1 rollout, 1 reward) in `ray start --head`
    # on a 2-core machine.
    num_cpus_per_rollout: float = 0.5
    num_gpus_per_rollout: float = 0.0
    num_cpus_per_reward: float = 0.5
    num_cpus_per_learner: float = 1.0
    num_gpus_per_learner: float = 0.0
    # Rollout worker i shares a placement bundle (and its GPU) with learner rank i.
    colocate: bool = False
    sync_bucket_mb: int = 64
    # Restarts of a dead rollout or reward actor before the run gives up on it
    # (learner ranks are never restarted: ZeRO-3 shards cannot be rebuilt).
    max_restarts: int = 3
    # Seconds a weight-sync broadcast may wait for a peer before it fails.
    sync_timeout_s: float = 300.0
    # Seconds to wait for the cluster to grant the placement group.
    placement_timeout_s: float = 120.0


@dataclass
class Config:
    """A whole run."""

    seed: int = 0
    output_dir: str = "outputs/run"
    runtime: str = "local"  # local | ray
    stages: list[str] = field(default_factory=lambda: ["sft", "grpo"])
    # auto: continue the run in output_dir if there is one; none: start afresh
    # (deletes that run's files); or a PATH to a checkpoint directory.
    resume: str = "auto"
    # Run a GPU recipe's layout on CPUs (see r2dist.rehearsal): the tiny model, the HF
    # engine, gloo, logical GPUs on a private Ray cluster, two steps per stage.
    rehearsal: bool = False
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    algorithm: AlgorithmConfig = field(default_factory=AlgorithmConfig)
    sft: SFTConfig = field(default_factory=SFTConfig)
    grpo: GRPOConfig = field(default_factory=GRPOConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    ray: RayConfig = field(default_factory=RayConfig)
