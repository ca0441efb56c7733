# Does GRPO beat continued SFT from a converged SFT model at equal compute? (issue 21)
#   python -m r2dist.sweep recipes/sweeps/rl_vs_sft.yaml
# 1. An SFT ladder (500 ... 8,000 steps, each its own cosine schedule): the plateau is
#    where doubling the steps moves held-out stp3 L2 avg by less than 0.01 m, read off
#    the report as each rung's paired Δ against sft_4000 (the baseline). A first pass
#    of this file stopped at 2,000 steps: 1,000 -> 2,000 still moved L2 by ~0.13 m at
#    every seed, so the ladder goes on to 4,000 at every seed (the arms start there) and to
#    8,000 at seed 0, the doubling check of sft_4000 (one seed: 8,000 steps cost as much
#    as the 4,000-step rung at two seeds). If sft_8000 still moves L2 by more than
#    0.01 m, sft_4000 is not yet the plateau and the report says so.
# 2. From that same plateau candidate (sft_4000, per seed), at matched step seconds:
#    grpo (lr 2e-5, the local recipe's), grpo_lr6e-5 (the geometric middle of 2e-5 and
#    the plateau's own final lr 2e-4), sft_more (the plateau run resumed from its last
#    checkpoint: its AdamW state, its schedule position, so its lr stays at the 2e-4 it
#    ended on), sft_restart (SFT again from the exported model: fresh AdamW, the local
#    recipe's warmup and cosine from 2e-3). Each arm's Δ is against the plateau model.
#    The verdict is the per-seed difference between the better GRPO arm and the better
#    continued-SFT arm (the contrasts below pair each GRPO arm with each SFT arm
#    directly), counted only when all three seeds agree (the report's "robust").
# Matched compute: 600 SFT steps against 100 GRPO steps at G = 8, both with the local
# recipe's bfloat16 autocast and prefix sharing; the report's train s column shows how
# close they came. Time, an estimate for two one-CPU trials at once: an SFT step took
# ~0.36 s early in the first pass, so the ladder is ~2.4 h of trial time (sft_8000
# alone ~50 min), the 18 arm and 5 lever trials ~2.3 h: ~2.4 h of wall time. The same
# steps later took up to twice as long on the same machine (its neighbours' load); the
# report's train s column has each trial's own.
# 3. The "format base", an analogue of RL without SFT: the paper's base model already
#    answers in format, the tiny random model never does (every GRPO advantage would be
#    0). sft_format is a short SFT (120 steps, its own schedule), which in one trial run
#    gave >= 50 % valid answers with an L2 far above the plateau's (not a result file:
#    format_base's row of the report is the measurement). From it, at matched step
#    seconds: format_grpo (GRPO) against format_sft (600 more SFT steps, fresh schedule),
#    compared directly by the format_grpo_vs_format_sft contrast.
# 4. The levers the paper names, each changed alone on grpo at the plateau, seed 0 only
#    (a diagnosis of why GRPO wins or loses there, not a tuning of it; the report marks
#    them one seed): group size 16, no KL penalty, the position term alone, sampling
#    temperature 1.0, and the plateau's own lr 2e-4.
name: rl_vs_sft
recipe: local
overrides: [data.synthetic_eval=1000, eval.num_samples=0, eval.base=false, logging.wandb=false, learner.prefix_sharing=true]
seeds: [0, 1, 2]
baseline: sft_4000
max_concurrent: 2
cpus_per_trial: 1
shared:
  # the longest first, so that it overlaps the rest
  sft_8000: {overrides: ["stages=[sft]", sft.steps=8000, eval.every_n_steps=2000], seeds: [0]}
  sft_500: {overrides: ["stages=[sft]", sft.steps=500]}
  sft_1000: {overrides: ["stages=[sft]", sft.steps=1000]}
  sft_2000: {overrides: ["stages=[sft]", sft.steps=2000, eval.every_n_steps=500]}
  sft_4000: {overrides: ["stages=[sft]", sft.steps=4000, eval.every_n_steps=1000]}  # its held-out curve
  sft_format: {overrides: ["stages=[sft]", sft.steps=120]}
variants:
  # the ladder, each rung paired with the plateau candidate
  sft_500: {shared: sft_500, group: ladder}
  sft_1000: {shared: sft_1000, group: ladder}
  sft_2000: {shared: sft_2000, group: ladder}
  sft_4000: {shared: sft_4000, group: ladder}
  sft_8000: {shared: sft_8000, group: ladder}
  # the arms from the plateau candidate
  grpo: {from: sft_4000, group: arms}
  grpo_lr6e-5: {from: sft_4000, overrides: [grpo.lr=6.0e-5], group: arms}
  sft_more: {continue: sft_4000, overrides: [sft.steps=4600, sft.schedule_steps=4000], group: arms}
  sft_restart: {from: sft_4000, overrides: ["stages=[sft]", sft.steps=600], group: arms}
  # RL without SFT, its analogue: from a model that answers in format but drives badly
  format_base: {shared: sft_format, group: format}
  format_grpo: {from: sft_format, group: format}
  format_sft: {from: sft_format, overrides: ["stages=[sft]", sft.steps=600], group: format}
  # the levers, one at a time from grpo's settings
  lever_G16: {from: sft_4000, overrides: [rollout.group_size=16], group: levers, seeds: [0]}
  lever_kl0: {from: sft_4000, overrides: [algorithm.kl_coef=0.0], group: levers, seeds: [0]}
  lever_pos_only:
    from: sft_4000
    overrides: [reward.weights.ste=0, reward.weights.vel=0, reward.weights.tem=0]
    group: levers
    seeds: [0]
  lever_temp1.0: {from: sft_4000, overrides: [rollout.temperature=1.0], group: levers, seeds: [0]}
  lever_lr2e-4: {from: sft_4000, overrides: [grpo.lr=2.0e-4], group: levers, seeds: [0]}
contrasts:
  grpo_vs_sft_more: [grpo, sft_more]
  grpo_vs_sft_restart: [grpo, sft_restart]
  grpo_lr6e-5_vs_sft_more: [grpo_lr6e-5, sft_more]
  grpo_lr6e-5_vs_sft_restart: [grpo_lr6e-5, sft_restart]
  format_grpo_vs_format_sft: [format_grpo, format_sft]
