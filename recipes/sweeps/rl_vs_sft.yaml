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
# Estimate on the 2-core machine, two one-CPU trials at once: per seed the ladder's
# 3,500 SFT steps ~2,300 s, the arms ~1,500 s, 7 evaluations of 1,000 scenes ~420 s
# (~60 s each: paper_small's 86 min of wall time less its step time on two slots, over
# its 19 runs): ~4,200 trial-seconds, so ~105 min for 3 seeds. paper_small with 3 seeds
# and prefix sharing on is ~64 min a seed (~190 min), ~4.9 h together; with seeds 1
# and 2 only for its shared stages and the 9 variants issue 21 item 5 names (~42 min a
# seed), ~4.2 h together.
# Not here yet: issue 21's "format base" (a short SFT reaching >= 50 % valid answers,
# then GRPO against SFT from it) is two more variants from one more shared stage.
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
  sft_2000: {overrides: ["stages=[sft]", sft.steps=2000]}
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
contrasts:
  grpo_vs_sft_more: [grpo, sft_more]
  grpo_vs_sft_restart: [grpo, sft_restart]
  grpo_lr6e-5_vs_sft_more: [grpo_lr6e-5, sft_more]
  grpo_lr6e-5_vs_sft_restart: [grpo_lr6e-5, sft_restart]
