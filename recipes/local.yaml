# The local default: a tiny random-weight Qwen2.5-VL trained with SFT then GRPO
# on synthetic scenes, in one process on 2 CPU cores (its wall time: README, docs/results/local_run.json).
#   python -m r2dist.launch recipe=local
# Tuned so that SFT beats the untrained model and GRPO beats SFT on held-out
# L2 and reward (figures in the README). Everything else is config.py's default.
output_dir: outputs/local
runtime: local
stages: [sft, grpo]
model:
  name_or_path: tiny
  attn_implementation: sdpa_gqa  # grouped heads inside SDPA, no repeat_kv copies (CPU only)
data:
  source: synthetic
  synthetic_train: 2000
  synthetic_eval: 200
  prompt_style: brief   # short prompts: every token counts at ~200 tokens a sample
  cot_style: brief      # the four steps in a few words each
  decimals: 1
  scene_hints: true     # the tiny vision tower cannot learn the cues in minutes
learner:
  backend: torch        # the same learner; plain torch is ~1.7x faster than ZeRO-3 in one process
  prefix_sharing: true  # each prompt once per group in the reference and update passes (~2x faster)
  mixed_precision: bfloat16  # forwards under bfloat16 autocast, float32 weights (tools/bench_sft.py)
sft:
  steps: 600
  batch_size: 16
  micro_batch_size: 16
  lr: 2.0e-3
  min_lr_ratio: 0.1
  warmup_steps: 20
  weight_decay: 0.0
  max_grad_norm: 1.0
grpo:
  steps: 100
  prompts_per_step: 8
  micro_batch_size: 64
  lr: 2.0e-5
  min_lr_ratio: 0.1
  log_samples_every: 20
rollout:
  engine: hf
  group_size: 8
  temperature: 0.6      # the biggest lever at this scale: 1.0 is too noisy to move the greedy answer
  max_new_tokens: 160
eval:
  num_samples: 200
  max_new_tokens: 160
  batch_size: 50
checkpoint:
  every_n_steps: 100
