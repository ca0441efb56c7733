# grpo_7b with Qwen2.5-VL-3B-Instruct (the paper's 3B variant); start it from
# the sft_3b model:
#   python -m r2dist.launch recipe=grpo_3b model.name_or_path=outputs/sft_3b/checkpoints/step_375
extends: grpo_7b
output_dir: outputs/grpo_3b
model:
  name_or_path: Qwen/Qwen2.5-VL-3B-Instruct
