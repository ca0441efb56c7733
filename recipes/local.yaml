# The local default: a tiny random-weight Qwen2.5-VL trained with SFT then GRPO
# on synthetic scenes, in one process on 2 CPU cores (issue 4, part 8).
#   python -m r2dist.launch recipe=local
# Placeholder values: the lead tunes them until SFT and GRPO both improve
# held-out L2 and reward.
output_dir: outputs/local
runtime: local
stages: [sft, grpo]
model:
  name_or_path: tiny
data:
  source: synthetic
  prompt_style: brief
  cot_style: brief
  decimals: 1
  scene_hints: true
rollout:
  engine: hf
  group_size: 8
  temperature: 0.7
  max_new_tokens: 96
eval:
  max_new_tokens: 96
