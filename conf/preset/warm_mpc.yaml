# @package _global_
# The best recipe measured so far (docs/guide/warm-start.md): DAgger from the causal predictive MPC (30 rounds of one
# episode per environment, 384 k frames at 64 environments), then the default PPO recipe fine-tuning the clone
# gently: the actor at 0.1 x the critic's learning rate, no entropy bonus, the first 200 updates critic only.
# On `large` the plain default recipe after the same warm start lost the clone (0.21 m -> 0.70 m in 1.5 M frames).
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
  warm_start: predictive_mpc
  warm_start_rounds: 30
  warm_start_polish_epochs: 0
  warm_start_epochs: 2
  warm_start_minibatch_envs: 16
  warm_start_lr: 1.0e-3
  warm_start_teacher_fraction: 1.0
  warm_start_teacher_fraction_decay: 0.5
  warm_start_log_std: -2.0
  warm_start_critic_updates: 200
  actor_lr_scale: 0.1
  entropy_coeff: 0.0
  total_frames: 5_000_000
