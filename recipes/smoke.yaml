# Every stage for a handful of steps: for CI and debugging.
#   python -m r2dist.launch recipe=smoke
# It runs the DeepSpeed learner (ZeRO-3, a world of one rank), so CI exercises it.
extends: local
output_dir: outputs/smoke
data:
  synthetic_train: 32
  synthetic_eval: 8
learner:
  backend: deepspeed
sft:
  steps: 4
  batch_size: 8
  micro_batch_size: 4
grpo:
  steps: 2
  prompts_per_step: 2
  micro_batch_size: 4
  log_samples_every: 1
rollout:
  group_size: 4
  max_new_tokens: 48
eval:
  num_samples: 8
  max_new_tokens: 48
  num_plots: 2
checkpoint:
  every_n_steps: 2  # so a smoke run writes (and can resume from) checkpoints
