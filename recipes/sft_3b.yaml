# sft_7b with Qwen2.5-VL-3B-Instruct (the paper's 3B variant). It writes its
# final model to outputs/sft_3b/models/sft, where grpo_3b starts by default.
#   python -m r2dist.launch recipe=sft_3b data.train_path=PATH data.eval_path=PATH
extends: sft_7b
output_dir: outputs/sft_3b
model:
  name_or_path: Qwen/Qwen2.5-VL-3B-Instruct
