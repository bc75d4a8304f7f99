# @package _global_
# The paper's exact training setting (section V.A): 16 parallel agents, 20-step updates, RMSprop 7e-4,
# max grad norm 0.5, gamma 0.99, 16 x 43.4 h of 0.05 s steps ~= 50 M frames.
env:
  num_envs: 16
train:
  # none of the pure-RL default's training-only ingredients (distance reward, push, auxiliary loss)
  distance_reward: 0.0
  disturbance_bias: 0.0
  aux_disturbance_coeff: 0.0
  # RL from scratch: no warm start (the default recipe's DAgger stage), the actor at the critic's rate
  warm_start: null
  actor_lr_scale: 1.0
  frames_per_env: 20
  total_frames: 50_000_000
  lr: 7.0e-4
  optimizer: rmsprop
  max_grad_norm: 0.5
  gamma: 0.99
  gae_lambda: 1.0
  value_scale: 100.0   # not a paper number: the critic output scale that keeps 16-env A2C stable here (config.yaml)
  # the paper's algorithm, whatever the default recipe is (docs/guide/training-recipe.md)
  algorithm: a2c
  lr_schedule: constant
  normalize_advantage: false
  clip_grad: joint
  critic_preview_steps: []
  entropy_coeff: 0.01
