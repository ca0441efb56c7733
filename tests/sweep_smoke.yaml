# A sweep small enough for the tests: the smoke recipe, one shared SFT stage, three variants.
name: smoke
recipe: smoke
overrides: [eval.base=false, logging.wandb=false, logging.progress=false]
seeds: [0]
baseline: grpo
shared:
  sft: {overrides: ["stages=[sft]"]}
variants:
  sft_only: {shared: sft, group: stages, paper_l2: 0.27}
  grpo: {from: sft, group: stages, paper_l2: 0.19}
  beta_0.02: {from: sft, overrides: [algorithm.kl_coef=0.02], group: beta, paper_l2: 0.21}
