# @package _global_
# The default recipe before the warm start (the training-recipe study's best pure-RL arm, ppo_privileged_stable):
# PPO with an asymmetric critic, advantage normalisation, per-network clipping and lr annealed to 0, from scratch,
# 5 M frames at 64 environments. Measured on `large` (DOB-Net n=64, 3 seeds): 0.287 m (0.251-0.308 m).
env:
  num_envs: 64
train:
  # PPO (the pure-RL default is the paper's A2C): Adam 3e-4 annealed, the critic's output scale for 64 envs
  algorithm: ppo
  optimizer: adam
  lr: 3.0e-4
  lr_schedule: linear
  value_scale: 10.0
  normalize_advantage: true
  clip_grad: separate
  critic_preview_steps: [0, 5, 10, 20, 40]
  # none of the pure-RL default's training-only ingredients (distance reward, push, auxiliary loss)
  distance_reward: 0.0
  disturbance_bias: 0.0
  aux_disturbance_coeff: 0.0
  # RL from scratch: no warm start (the default recipe's DAgger stage), the actor at the critic's rate
  warm_start: null
  actor_lr_scale: 1.0
  entropy_coeff: 0.01
  total_frames: 5_000_000
