# grpo_7b with Qwen2.5-VL-3B-Instruct (the paper's 3B variant), started from
# the model sft_3b writes by default (OUTPUT_DIR/models/sft of sft_3b):
#   python -m r2dist.launch recipe=sft_3b
#   python -m r2dist.launch recipe=grpo_3b
# From an SFT model elsewhere, and RL without SFT (GRPO from the base model):
#   python -m r2dist.launch recipe=grpo_3b model.name_or_path=/data/outputs/sft_3b/models/sft output_dir=/data/outputs/grpo_3b
#   python -m r2dist.launch recipe=grpo_3b model.name_or_path=Qwen/Qwen2.5-VL-3B-Instruct output_dir=outputs/grpo_3b_no_sft
extends: grpo_7b
output_dir: outputs/grpo_3b
model:
  name_or_path: ./outputs/sft_3b/models/sft
