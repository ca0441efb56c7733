# grpo_7b_split with rollouts one step ahead of the learner: the 4 vLLM engines
# sample the batch of step t+1 while the 4 ZeRO-3 ranks train on step t, and the
# loss corrects for the one version of staleness (docs/method.md §3.4, docs/ray.md).
# Not yet run on GPUs; its layout is rehearsed on CPUs (rehearsal=true).
#   python -m r2dist.launch recipe=grpo_7b_async
extends: grpo_7b_split
output_dir: outputs/grpo_7b_async
algorithm:
  max_staleness: 1
