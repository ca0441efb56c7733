# grpo_7b with learner and rollout on separate GPUs of one 8-GPU node:
# 4 DeepSpeed ZeRO-3 learner ranks + 4 vLLM engines (1 GPU each), weights
# broadcast over NCCL after each update (docs/gpu.md has the memory budget).
# Like grpo_7b it starts from sft_7b's model (outputs/sft_7b/models/sft):
#   python -m r2dist.launch recipe=grpo_7b_split
extends: grpo_7b
output_dir: outputs/grpo_7b_split
rollout:
  num_workers: 4
  tensor_parallel_size: 1
  gpu_memory_utilization: 0.85
  sleep_when_idle: false  # its GPUs are its own
learner:
  num_ranks: 4
ray:
  colocate: false
  num_gpus_per_learner: 1.0
  num_gpus_per_rollout: 1.0
