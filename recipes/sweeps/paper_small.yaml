# The paper's ablations at the local scale (tiny model, synthetic scenes, 2 CPU cores):
#   python -m r2dist.sweep recipes/sweeps/paper_small.yaml
# Every variant is evaluated on the same 1,000 held-out synthetic scenes and paired with
# sft_grpo (the local recipe: SFT 600 steps, then GRPO 100 steps with G = 8).
# Seeds: 0, 1 and 2 for the shared SFT stages and for the variants whose seed-0 calls
# looked beyond the evaluation's noise in an earlier one-seed run (at 0e7da7a: git show
# 6d54d9f:docs/results/paper_small.json);
# seed 0 only for the rest, whose rows the report marks as one seed. RL from the base
# model is not here: the tiny random model never answers in format, so its GRPO has no
# signal; rl_without_sft.yaml is the analogue (GRPO from a short SFT stage).
# Time: the sweep's wall time and each trial's training seconds are in its report
# (docs/results/paper_small.json: wall_s, and train s per variant), run at 6d54d9f on the
# 2-core machine with three trials sharing the two CPUs. A sweep's output directory lives
# on its machine: start it early in a working session.
name: paper_small
recipe: local
overrides: [data.synthetic_eval=1000, eval.num_samples=0, eval.base=false, logging.wandb=false, learner.prefix_sharing=true]
seeds: [0, 1, 2]
baseline: sft_grpo
# Three trials share the two CPUs (one torch thread each), as in rl_vs_sft.yaml: one-thread
# trials side by side outrun one two-thread trial at this model size (the small matmuls
# do not keep two threads busy), and three at once leave no core idle in a phase's tail.
max_concurrent: 3
cpus_per_trial: 0.66
paper: {model: Qwen2.5-VL-7B, data: nuScenes val, metric: average L2 (m), protocol: autodrive_r2}
shared:
  sft: {overrides: ["stages=[sft]"]}
  # The local recipe's brief chain without its step labels / without its check step: the
  # full-length template chains would also change the length (13-16x the characters).
  sft_no_structure: {overrides: ["stages=[sft]", data.cot_style=brief_no_structure]}
  sft_no_reflection: {overrides: ["stages=[sft]", data.cot_style=brief_no_reflection]}
variants:
  # training stages
  sft_only: {shared: sft, group: stages, paper_l2: 0.27}
  sft_grpo: {from: sft, group: stages, paper_l2: 0.19}
  # SFT again from the SFT model instead of GRPO (a fresh AdamW and the local recipe's
  # schedule, as rl_vs_sft's sft_restart), for about the GRPO stage's step seconds (600
  # steps, as there; the report's train s column shows how close they came)
  sft_continued: {from: sft, overrides: ["stages=[sft]", sft.steps=600], group: stages}
  # SFT data (then GRPO, as in the paper)
  grpo_no_structure: {from: sft_no_structure, group: sft_data, paper_l2: 0.25}
  grpo_no_reflection: {from: sft_no_reflection, group: sft_data, paper_l2: 0.23}
  # each reward term removed
  no_pos: {from: sft, overrides: [reward.weights.pos=0], group: reward_terms, paper_l2: 0.53}
  no_ste: {from: sft, seeds: [0], overrides: [reward.weights.ste=0], group: reward_terms, paper_l2: 0.21}
  no_vel: {from: sft, seeds: [0], overrides: [reward.weights.vel=0], group: reward_terms, paper_l2: 0.22}
  no_tem: {from: sft, seeds: [0], overrides: [reward.weights.tem=0], group: reward_terms, paper_l2: 0.24}
  # hyperparameters
  lambda_decaying:
    from: sft
    overrides: [reward.weights.pos=0.4, reward.weights.ste=0.3, reward.weights.vel=0.2, reward.weights.tem=0.1]
    group: lambda
    paper_l2: 0.22
    seeds: [0]
  beta_0.02: {from: sft, seeds: [0], overrides: [algorithm.kl_coef=0.02], group: beta, paper_l2: 0.21}
  beta_0.06: {from: sft, overrides: [algorithm.kl_coef=0.06], group: beta, paper_l2: 0.20}
  G2: {from: sft, overrides: [rollout.group_size=2], group: group_size, paper_l2: 0.23}
  G4: {from: sft, overrides: [rollout.group_size=4], group: group_size, paper_l2: 0.20}
  G6: {from: sft, overrides: [rollout.group_size=6], group: group_size, paper_l2: 0.19}
