# Every stage for a handful of steps: for CI and debugging (< 2 minutes).
#   python -m r2dist.launch recipe=smoke
extends: local
output_dir: outputs/smoke
data:
  synthetic_train: 32
  synthetic_eval: 8
sft:
  steps: 4
grpo:
  steps: 2
eval:
  num_samples: 8
checkpoint:
  every_n_steps: 2  # so a smoke run writes (and can resume from) checkpoints
