# @package _global_
# The A2C recipe that was this project's default before the training-recipe study (docs/experiments/training-recipe-study.md):
# the paper's A2C hyperparameters at 256 environments with critic value scale 10. The models shipped before the
# study (pretrained/, except those the study retrained) were trained with it.
env:
  num_envs: 256
train:
  # none of the pure-RL default's training-only ingredients (distance reward, push, auxiliary loss)
  distance_reward: 0.0
  disturbance_bias: 0.0
  aux_disturbance_coeff: 0.0
  # RL from scratch: no warm start (the default recipe's DAgger stage), the actor at the critic's rate
  warm_start: null
  actor_lr_scale: 1.0
  algorithm: a2c
  optimizer: rmsprop
  lr: 7.0e-4
  lr_schedule: constant
  normalize_advantage: false
  clip_grad: joint
  critic_preview_steps: []
  entropy_coeff: 0.01
  value_scale: 10.0
  total_frames: 50_000_000
