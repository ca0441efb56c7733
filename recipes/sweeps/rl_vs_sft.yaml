# Does GRPO beat continued SFT from a converged SFT model at equal compute? (issue 21)
#   python -m r2dist.sweep recipes/sweeps/rl_vs_sft.yaml
# Sized to finish inside one working session on 2 cores: a sweep's output directory lives
# on the machine that ran it, so a sweep that spans sessions may lose its finished runs
# (it did once: the first pass of this file, with a 500 ... 8,000-step SFT ladder, was
# lost before its report was written). What that pass taught is kept in the design:
# 1. The plateau candidate is SFT for 4,000 steps (its own cosine schedule), at three
#    seeds, evaluated on the held-out set every 1,000 steps: the report's convergence
#    table has each seed's curve and the slope of its training loss. The first pass saw
#    1,000 -> 2,000 steps still move stp3 L2 avg by ~0.13 m at every seed, and the
#    4,000-step curve flat over its last 1,000 steps at seed 0 (no result file).
#    The issue's doubling check (8,000 steps against 4,000) and the levers are in
#    rl_vs_sft_levers.yaml, which retrains sft_4000 at seed 0 with this file's settings.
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
# close they came. Three trials share the two CPUs (0.66 CPU, one torch thread each), so
# that the three 4,000-step runs end together; every arm runs under the same sharing.
# Time, an estimate: ~50 min for the plateau stage, ~50 min for the 12 arm trials.
name: rl_vs_sft
recipe: local
overrides: [data.synthetic_eval=1000, eval.num_samples=0, eval.base=false, logging.wandb=false, learner.prefix_sharing=true]
seeds: [0, 1, 2]
baseline: sft_4000
max_concurrent: 3
cpus_per_trial: 0.66
shared:
  sft_4000: {overrides: ["stages=[sft]", sft.steps=4000, eval.every_n_steps=1000]}  # its held-out curve
variants:
  sft_4000: {shared: sft_4000, group: plateau}
  # the arms from the plateau candidate
  grpo: {from: sft_4000, group: arms}
  grpo_lr6e-5: {from: sft_4000, overrides: [grpo.lr=6.0e-5], group: arms}
  sft_more: {continue: sft_4000, overrides: [sft.steps=4600, sft.schedule_steps=4000], group: arms}
  sft_restart: {from: sft_4000, overrides: ["stages=[sft]", sft.steps=600], group: arms}
contrasts:
  grpo_vs_sft_more: [grpo, sft_more]
  grpo_vs_sft_restart: [grpo, sft_restart]
  grpo_lr6e-5_vs_sft_more: [grpo_lr6e-5, sft_more]
  grpo_lr6e-5_vs_sft_restart: [grpo_lr6e-5, sft_restart]
