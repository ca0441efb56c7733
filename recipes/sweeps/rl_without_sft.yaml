# RL without SFT, its analogue on the tiny model (issue 21, item 3's "format base").
#   python -m r2dist.sweep recipes/sweeps/rl_without_sft.yaml
# The paper's base model already answers in format; the tiny random model never does, so
# GRPO from it sees a reward of 0 for every sample and every advantage is 0. The format
# base is a short SFT (120 steps, its own schedule) that reaches >= 50 % valid answers
# with an L2 far above the plateau's (format_base's row of the report is the
# measurement). From it, at matched step seconds, as in rl_vs_sft.yaml: format_grpo
# (100 GRPO steps at G = 8) against format_sft (600 more SFT steps, fresh schedule),
# compared directly by the format_grpo_vs_format_sft contrast. Same common overrides and
# trial sharing as rl_vs_sft.yaml. Time, an estimate: ~30 min.
name: rl_without_sft
recipe: local
overrides: [data.synthetic_eval=1000, eval.num_samples=0, eval.base=false, logging.wandb=false, learner.prefix_sharing=true]
seeds: [0, 1, 2]
baseline: format_base
max_concurrent: 3
cpus_per_trial: 0.66
shared:
  sft_format: {overrides: ["stages=[sft]", sft.steps=120]}
variants:
  format_base: {shared: sft_format, group: format}
  format_grpo: {from: sft_format, group: format}
  format_sft: {from: sft_format, overrides: ["stages=[sft]", sft.steps=600], group: format}
contrasts:
  format_grpo_vs_format_sft: [format_grpo, format_sft]
