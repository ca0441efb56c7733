# The doubling check of rl_vs_sft.yaml's plateau candidate (issue 21, item 3), at seed 0.
#   python -m r2dist.sweep recipes/sweeps/rl_vs_sft_plateau.yaml
# The plateau is where doubling the SFT steps moves held-out stp3 L2 avg by less than
# 0.01 m: sft_8000 (its own cosine schedule, evaluated every 2,000 steps) paired with
# sft_4000, rl_vs_sft.yaml's plateau candidate at seed 0 with the same settings (a copy of
# rl_vs_sft's own run directory, same config, is found finished and not trained again).
# One seed: 8,000 steps cost as much as the 4,000-step stage at two. Time, an estimate:
# ~50 min for sft_8000 on one CPU (and as much again for sft_4000 if it is trained here).
name: rl_vs_sft_plateau
recipe: local
overrides: [data.synthetic_eval=1000, eval.num_samples=0, eval.base=false, logging.wandb=false, learner.prefix_sharing=true]
seeds: [0]
baseline: sft_4000
max_concurrent: 2
cpus_per_trial: 1
shared:
  sft_8000: {overrides: ["stages=[sft]", sft.steps=8000, eval.every_n_steps=2000]}
  sft_4000: {overrides: ["stages=[sft]", sft.steps=4000, eval.every_n_steps=1000]}
variants:
  sft_4000: {shared: sft_4000, group: plateau}
  sft_8000: {shared: sft_8000, group: plateau}
