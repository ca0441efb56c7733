# The paper's ablations at its own scale (Qwen2.5-VL-7B, nuScenes), for a GPU cluster:
#   ray job submit --working-dir . -- python -m r2dist.sweep recipes/sweeps/paper.yaml --max-concurrent 1
# Each trial takes the 8 GPUs its recipe places (sft_7b, grpo_7b). Checked by --dry-run
# in the tests; not yet run.
name: paper
recipe: grpo_7b
overrides: [eval.base=false]
seeds: [0]
baseline: sft_grpo
paper: {model: Qwen2.5-VL-7B, data: nuScenes val, metric: average L2 (m), protocol: autodrive_r2}
shared:
  sft: {recipe: sft_7b}
  sft_no_structure: {recipe: sft_7b, overrides: [data.cot_style=no_structure]}
  sft_no_reflection: {recipe: sft_7b, overrides: [data.cot_style=no_reflection]}
variants:
  sft_only: {shared: sft, group: stages, paper_l2: 0.27}
  grpo_from_base: {overrides: [model.name_or_path=Qwen/Qwen2.5-VL-7B-Instruct], group: stages, paper_l2: 0.33}
  sft_grpo: {from: sft, group: stages, paper_l2: 0.19}
  grpo_no_structure: {from: sft_no_structure, group: sft_data, paper_l2: 0.25}
  grpo_no_reflection: {from: sft_no_reflection, group: sft_data, paper_l2: 0.23}
  no_pos: {from: sft, overrides: [reward.weights.pos=0], group: reward_terms, paper_l2: 0.53}
  no_ste: {from: sft, overrides: [reward.weights.ste=0], group: reward_terms, paper_l2: 0.21}
  no_vel: {from: sft, overrides: [reward.weights.vel=0], group: reward_terms, paper_l2: 0.22}
  no_tem: {from: sft, overrides: [reward.weights.tem=0], group: reward_terms, paper_l2: 0.24}
  lambda_decaying:
    from: sft
    overrides: [reward.weights.pos=0.4, reward.weights.ste=0.3, reward.weights.vel=0.2, reward.weights.tem=0.1]
    group: lambda
    paper_l2: 0.22
  beta_0.02: {from: sft, overrides: [algorithm.kl_coef=0.02], group: beta, paper_l2: 0.21}
  beta_0.06: {from: sft, overrides: [algorithm.kl_coef=0.06], group: beta, paper_l2: 0.20}
  G2: {from: sft, overrides: [rollout.group_size=2], group: group_size, paper_l2: 0.23}
  G4: {from: sft, overrides: [rollout.group_size=4], group: group_size, paper_l2: 0.20}
  G8: {from: sft, overrides: [rollout.group_size=8], group: group_size, paper_l2: 0.19}
