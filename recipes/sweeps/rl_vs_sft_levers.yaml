# Why GRPO wins or loses at the SFT plateau (issue 21, item 4), at seed 0.
#   python -m r2dist.sweep recipes/sweeps/rl_vs_sft_levers.yaml
# sft_4000 is rl_vs_sft.yaml's plateau candidate at seed 0, retrained here with the same
# settings (a sweep's run directories do not outlive the machine that ran them; a copy of
# rl_vs_sft's own run directory, same config, is found finished and not trained again).
# grpo is rl_vs_sft.yaml's arm; each lever
# changes one setting of it, the levers the paper names: group size 16, no KL penalty,
# the position term alone, sampling temperature 1.0, and the plateau's own lr 2e-4.
# A diagnosis at one seed, not a tuning: the report marks every row one seed.
# Time, an estimate: ~30 min for the SFT run, ~25 min for the six GRPO trials.
name: rl_vs_sft_levers
recipe: local
overrides: [data.synthetic_eval=1000, eval.num_samples=0, eval.base=false, logging.wandb=false, learner.prefix_sharing=true]
seeds: [0]
baseline: sft_4000
max_concurrent: 2
cpus_per_trial: 1
shared:
  sft_4000: {overrides: ["stages=[sft]", sft.steps=4000, eval.every_n_steps=1000]}
variants:
  sft_4000: {shared: sft_4000, group: plateau}
  grpo: {from: sft_4000, group: levers}
  lever_G16: {from: sft_4000, overrides: [rollout.group_size=16], group: levers}
  lever_kl0: {from: sft_4000, overrides: [algorithm.kl_coef=0.0], group: levers}
  lever_pos_only:
    from: sft_4000
    overrides: [reward.weights.ste=0, reward.weights.vel=0, reward.weights.tem=0]
    group: levers
  lever_temp1.0: {from: sft_4000, overrides: [rollout.temperature=1.0], group: levers}
  lever_lr2e-4: {from: sft_4000, overrides: [grpo.lr=2.0e-4], group: levers}
