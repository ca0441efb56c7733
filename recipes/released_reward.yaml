# grpo_7b with the reward of the authors' released training code instead of
# the paper's text (docs/method.md §4), as far as the config can say it.
#   python -m r2dist.launch recipe=released_reward model.name_or_path=outputs/sft_7b/checkpoints/step_375
#
# Expressed here: weights (pos 1, ste 0, vel 1, tem 1) and r_acc = 1 / (1 + P)
# (transform inv, the default).
# Not expressible by config: the released code reads speed and steering only
# from literal text in the answer, so in practice only the position term acts
# (approximate that with the override line below), and it adds a +0.2 bonus
# for answers of 320-512 tokens when accuracy > 0.1 (that needs a user reward
# through reward.custom, see r2dist.rewards.loader).
#   python -m r2dist.launch recipe=released_reward reward.weights.vel=0 reward.weights.tem=0 output_dir=outputs/released_reward_pos_only
extends: grpo_7b
output_dir: outputs/released_reward
reward:
  weights: {pos: 1.0, ste: 0.0, vel: 1.0, tem: 1.0}
  transform: inv
