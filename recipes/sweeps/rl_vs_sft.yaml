# Does GRPO beat continued SFT from a converged SFT model at equal compute? (issue 21)
#   python -m r2dist.sweep recipes/sweeps/rl_vs_sft.yaml
# 1. An SFT ladder (500, 1,000, 2,000 steps, each its own cosine schedule): the plateau is
#    where doubling the steps moves held-out stp3 L2 avg by less than 0.01 m, read off
#    the report as sft_1000's paired Δ against sft_2000 (the baseline) at every seed. If
#    it moves more, the tiny model is still learning: raise data.synthetic_train and add
#    a rung before trusting the arms.
# 2. From that same plateau model (sft_2000, per seed), at matched step seconds:
#    grpo (lr 2e-5, the local recipe's), grpo_lr6e-5 (the geometric middle of 2e-5 and
#    the plateau's own lr 2e-4), sft_more (the plateau run resumed from its last
#    checkpoint: its AdamW state, its schedule position, so its lr stays at the 2e-4 it
#    ended on), sft_restart (SFT again from the exported model: fresh AdamW, the local
#    recipe's warmup and cosine from 2e-3). Each arm's Δ is against the plateau model.
#    The verdict is the per-seed difference between the better GRPO arm and the better
#    continued-SFT arm (the contrasts below pair each GRPO arm with each SFT arm
#    directly), counted only when all three seeds agree (the report's "robust").
# Matched compute: 100 GRPO steps at G = 8 took 528 s with prefix sharing off at one
# thread beside another trial (docs/ablations.md), ~380 s with it on (~1.4x faster,
# paper_small.yaml); an SFT step took 0.62-0.68 s there, so 600 SFT steps (~390 s).
# Those step times are float32's. The local recipe now runs the learner in bfloat16
# autocast: 600 SFT steps took ~300 s there against ~500 s in float32
# (docs/results/sft_precision.json), and GRPO's learner passes are faster too (not yet
# timed at one thread). Estimate, two one-CPU trials at once: per seed the SFT of the
# ladder, sft_format and the three SFT arms (5,420 steps) ~2,700 s, three GRPO arms
# at most ~1,150 s, 13 evaluations of 1,000 scenes ~780 s: ~4,630 trial-seconds, so
# ~115 min for 3 seeds.
# 3. The "format base", an analogue of RL without SFT: the paper's base model already
#    answers in format, the tiny random model never does (every GRPO advantage would be
#    0). sft_format is a short SFT (120 steps, its own schedule), which in one trial run
#    gave >= 50 % valid answers with an L2 far above the plateau's (not a result file:
#    format_base's row of the report is the measurement). From it, at matched step
#    seconds: format_grpo (GRPO) against format_sft (600 more SFT steps, fresh schedule),
#    compared directly by the format_grpo_vs_format_sft contrast.
name: rl_vs_sft
recipe: local
overrides: [data.synthetic_eval=1000, eval.num_samples=0, eval.base=false, logging.wandb=false, learner.prefix_sharing=true]
seeds: [0, 1, 2]
baseline: sft_2000
max_concurrent: 2
cpus_per_trial: 1
shared:
  sft_500: {overrides: ["stages=[sft]", sft.steps=500]}
  sft_1000: {overrides: ["stages=[sft]", sft.steps=1000]}
  sft_2000: {overrides: ["stages=[sft]", sft.steps=2000, eval.every_n_steps=500]}  # its held-out curve
  sft_format: {overrides: ["stages=[sft]", sft.steps=120]}
variants:
  # the ladder, each paired with the plateau candidate
  sft_500: {shared: sft_500, group: ladder}
  sft_1000: {shared: sft_1000, group: ladder}
  sft_2000: {shared: sft_2000, group: ladder}
  # the arms from the plateau model
  grpo: {from: sft_2000, group: arms}
  grpo_lr6e-5: {from: sft_2000, overrides: [grpo.lr=6.0e-5], group: arms}
  sft_more: {continue: sft_2000, overrides: [sft.steps=2600, sft.schedule_steps=2000], group: arms}
  sft_restart: {from: sft_2000, overrides: ["stages=[sft]", sft.steps=600], group: arms}
  # RL without SFT, its analogue: from a model that answers in format but drives badly
  format_base: {shared: sft_format, group: format}
  format_grpo: {from: sft_format, group: format}
  format_sft: {from: sft_format, overrides: ["stages=[sft]", sft.steps=600], group: format}
contrasts:
  grpo_vs_sft_more: [grpo, sft_more]
  grpo_vs_sft_restart: [grpo, sft_restart]
  grpo_lr6e-5_vs_sft_more: [grpo_lr6e-5, sft_more]
  grpo_lr6e-5_vs_sft_restart: [grpo_lr6e-5, sft_restart]
  format_grpo_vs_format_sft: [format_grpo, format_sft]
