# Stage 1 of the paper (docs/method.md §2): SFT of Qwen2.5-VL-7B-Instruct on the
# four-step CoT dataset (nuScenesR²-6K), 8 GPUs under Ray, DeepSpeed ZeRO-3.
#   python -m r2dist.launch recipe=sft_7b data.train_path=PATH data.eval_path=PATH
# It writes the final model to OUTPUT_DIR/models/sft (outputs/sft_7b/models/sft),
# where grpo_7b starts by default. With eval.enabled=false (no vLLM engines at
# all), score the model's answers afterwards with tools/evaluate.py.
# The paper: "In both stages, the learning rate is set to 5e-7 with an
# accumulated total batch size of 8." It gives no SFT epoch count: one epoch is
# ours (as its RL stage), and so are the schedule and clipping (docs/method.md §7).
output_dir: outputs/sft_7b
runtime: ray
stages: [sft]
model:
  name_or_path: Qwen/Qwen2.5-VL-7B-Instruct
  dtype: bfloat16
  max_pixels: 401408
  gradient_checkpointing: true  # ours: activations of 7B at long CoT lengths
  freeze_vision: false  # docs/method.md §2: the vision tower is trained too
data:
  source: disk
  train_path: data/nuscenes_r2_6k/train  # dataset directories (samples.jsonl + images/)
  eval_path: data/nuscenes/val
  cot_style: full
  prompt_style: paper
  decimals: 2
sft:
  steps: 750  # ours: one epoch of 6,000 samples at 8 per step
  batch_size: 8  # paper: "an accumulated total batch size of 8" (1 per GPU)
  micro_batch_size: 1
  lr: 5.0e-7  # paper: "the learning rate is set to 5e-7"
  min_lr_ratio: 0.1  # ours
  warmup_steps: 0
  schedule: cosine  # ours, as the released GRPO script
  weight_decay: 0.0
  max_grad_norm: 1.0  # ours
learner:
  backend: deepspeed
  zero_stage: 3
  num_ranks: 8
# The run evaluates the base model and the SFT model (eval.enabled) with vLLM:
# one engine per GPU beside a learner rank, as in grpo_7b. The HF engine would
# decode 7B answers of up to 4k tokens on CPU. An engine only generates during
# the evaluations and sleeps while the learner trains; the post-SFT evaluation
# loads the exported model (OUTPUT_DIR/models/sft) from disk, so no weight sync
# is involved.
rollout:
  engine: vllm
  num_workers: 8
  tensor_parallel_size: 1
  gpu_memory_utilization: 0.4  # beside the SFT learner's resident ZeRO-3 state (docs/gpu.md)
  max_new_tokens: 4096  # the engine's context is the prompt budget + this: >= eval.max_new_tokens
  sleep_when_idle: true  # the base-eval engines hold ~1 GiB each while SFT trains
ray:
  colocate: true  # learner rank i and engine i share GPU i
  num_gpus_per_learner: 0.5
  num_gpus_per_rollout: 0.5
eval:
  max_new_tokens: 4096  # greedy decoding, as grpo_7b
checkpoint:
  every_n_steps: 250
  keep_last: 2

# SFT ablations (docs/method.md §2), as override lines (each trains on the
# chain rebuilt in that style: tests/test_recipes.py checks each line):
#   python -m r2dist.launch recipe=sft_7b data.cot_style=no_structure output_dir=outputs/sft_7b_no_structure
#   python -m r2dist.launch recipe=sft_7b data.cot_style=no_reflection output_dir=outputs/sft_7b_no_reflection
#   python -m r2dist.launch recipe=sft_7b data.cot_style=none output_dir=outputs/sft_7b_answer_only
