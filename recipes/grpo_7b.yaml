# Stage 2 of the paper (docs/method.md §3): GRPO with the physics-grounded reward, the
# paper's hyperparameters (and those of the authors' released run script),
# 8 GPUs under Ray: vLLM rollout, DeepSpeed ZeRO-3 learner.
# First sft_7b (it writes outputs/sft_7b/models/sft), then this recipe starts there:
#   python -m r2dist.launch recipe=sft_7b
#   python -m r2dist.launch recipe=grpo_7b
# An SFT run elsewhere (another output_dir, a cluster's shared volume):
#   python -m r2dist.launch recipe=grpo_7b model.name_or_path=/data/outputs/sft_7b/models/sft output_dir=/data/outputs/grpo_7b
# Relative paths are taken from the launching directory and recorded absolute
# in OUTPUT_DIR/config.yaml; on a cluster give paths on the shared volume
# (cluster/README.md).
output_dir: outputs/grpo_7b
runtime: ray
stages: [grpo]
model:
  # The paper starts GRPO from the stage-1 SFT model, which is also the frozen
  # KL reference: where sft_7b writes its final model by default
  # (OUTPUT_DIR/models/sft). The "RL without SFT" ablation (bottom) passes the
  # base model id instead.
  name_or_path: ./outputs/sft_7b/models/sft
  dtype: bfloat16
  max_pixels: 401408
  gradient_checkpointing: true  # ours: memory
data:
  source: disk
  train_path: data/nuscenes_r2_6k/train
  eval_path: data/nuscenes/val
  prompt_style: paper
  decimals: 2
rollout:
  engine: vllm
  num_workers: 8  # ours: one engine per GPU, colocated with a learner rank
  tensor_parallel_size: 1
  gpu_memory_utilization: 0.4  # ours: beside the learner's resident ZeRO-3 state (20.3 GiB, docs/gpu.md)
  group_size: 6  # G
  temperature: 1.0
  top_p: 0.95
  max_new_tokens: 4096
  sleep_when_idle: true  # ours: free vLLM memory while the learner trains
reward:
  transform: inv  # r_acc = 1 / (1 + P), see docs/method.md §4
  num_workers: 8  # ours: the batch's 48 answers scored in parallel, 6 per CPU actor
algorithm:
  advantage_std: sample
  kl_estimator: k3
  kl_coef: 0.04  # beta
  kl_clamp: 10.0
  clip_eps_low: 0.2
  clip_eps_high: 0.2
  loss_agg: seq-mean-token-mean
  num_iterations: 1
grpo:
  steps: 750
  prompts_per_step: 8  # 1 prompt per GPU, accumulated total batch 8
  micro_batch_size: 2  # ours: 4k-token responses over a 152k vocabulary
  lr: 5.0e-7
  schedule: cosine
  weight_decay: 0.01
  max_grad_norm: 5.0
learner:
  backend: deepspeed
  zero_stage: 3
  num_ranks: 8
ray:
  colocate: true  # ours: rollout and learner share the 8 GPUs
  num_gpus_per_learner: 0.5
  num_gpus_per_rollout: 0.5
  num_cpus_per_reward: 1.0  # one core per reward actor (8 of the GPU node's CPUs)
eval:
  max_new_tokens: 4096  # evaluation decodes greedily
checkpoint:
  every_n_steps: 50
  keep_last: 2

# Ablations of the paper (docs/method.md §3), as override lines (add an output_dir each):
# without each reward term:
#   python -m r2dist.launch recipe=grpo_7b reward.weights.pos=0 output_dir=outputs/grpo_7b_no_pos
#   python -m r2dist.launch recipe=grpo_7b reward.weights.ste=0 output_dir=outputs/grpo_7b_no_ste
#   python -m r2dist.launch recipe=grpo_7b reward.weights.vel=0 output_dir=outputs/grpo_7b_no_vel
#   python -m r2dist.launch recipe=grpo_7b reward.weights.tem=0 output_dir=outputs/grpo_7b_no_tem
# weights (lambda) = (0.4, 0.3, 0.2, 0.1) for (pos, ste, vel, tem):
#   python -m r2dist.launch recipe=grpo_7b reward.weights.pos=0.4 reward.weights.ste=0.3 reward.weights.vel=0.2 reward.weights.tem=0.1 output_dir=outputs/grpo_7b_lambda
# beta (KL coefficient) in {0.02, 0.04, 0.06}:
#   python -m r2dist.launch recipe=grpo_7b algorithm.kl_coef=0.02 output_dir=outputs/grpo_7b_kl002
#   python -m r2dist.launch recipe=grpo_7b algorithm.kl_coef=0.06 output_dir=outputs/grpo_7b_kl006
# G in {2, 4, 6, 8}:
#   python -m r2dist.launch recipe=grpo_7b rollout.group_size=2 output_dir=outputs/grpo_7b_g2
#   python -m r2dist.launch recipe=grpo_7b rollout.group_size=4 output_dir=outputs/grpo_7b_g4
#   python -m r2dist.launch recipe=grpo_7b rollout.group_size=8 output_dir=outputs/grpo_7b_g8
# RL without SFT (GRPO from the base model):
#   python -m r2dist.launch recipe=grpo_7b model.name_or_path=Qwen/Qwen2.5-VL-7B-Instruct output_dir=outputs/grpo_7b_no_sft
