# Does bfloat16 mixed precision change what SFT learns? (issue 23: the SFT speed-up must
# leave the held-out figures unchanged within noise)
#   python -m r2dist.sweep recipes/sweeps/sft_precision.yaml
# The local recipe's SFT stage (600 steps) twice per seed, float32 forwards against
# bfloat16 autocast over float32 weights (learner.mixed_precision), each evaluated on
# the same 1,000 held-out scenes: the report pairs them scene by scene, per seed, and
# across the three seeds (a t interval; "robust" only if every seed agrees).
name: sft_precision
recipe: local
overrides: ["stages=[sft]", data.synthetic_eval=1000, eval.num_samples=0, eval.base=false, logging.wandb=false]
seeds: [0, 1, 2]
baseline: float32
max_concurrent: 2
cpus_per_trial: 1
variants:
  float32: {overrides: [learner.mixed_precision=none]}
  bfloat16: {overrides: [learner.mixed_precision=bfloat16]}
