# @package _global_
# Distillation from a model-based teacher (docs/guide/warm-start.md): DAgger from the causal predictive MPC, which plans
# with the vehicle's model and the model-based disturbance-observer estimate, so this recipe needs the model the
# paper's method does without. 60 rounds of one episode per environment (768 k frames at 64 environments), then
# 30 polish epochs over all rounds' data, and no RL frames (train.total_frames: 0). The default recipe before the
# pure-RL default; every model of the distilled reproduction (results/reproduce/distill-0M-64envs/) was trained
# with exactly these keys. Measured (DOB-Net n=64, seeds 0-2, 100 seeded episodes): 0.116-0.120 m on `large`.
# train.total_frames=N adds N frames of the gentle PPO stage below after the clone (measured worse on distance).
env:
  num_envs: 64
train:
  total_frames: 0
  frames_per_env: 20
  gamma: 0.99
  gae_lambda: 1.0
  lr: 3.0e-4
  lr_schedule: linear
  optimizer: adam
  max_grad_norm: 0.5
  clip_grad: separate
  value_scale: 10.0
  reward_scale: 1.0
  normalize_return: false
  normalize_advantage: true
  entropy_coeff: 0.0
  critic_coeff: 0.5
  loss_critic_type: l2
  critic_preview_steps: [0, 5, 10, 20, 40]
  algorithm: ppo
  ppo_epochs: 4
  ppo_minibatches: 4
  ppo_clip: 0.2
  desired_kl: null
  distance_reward: 0.0
  disturbance_bias: 0.0
  aux_disturbance_coeff: 0.0
  warm_start: predictive_mpc
  warm_start_rounds: 60
  warm_start_epochs: 2
  warm_start_minibatch_envs: 16
  warm_start_polish_epochs: 30
  warm_start_lr: 1.0e-3
  warm_start_max_grad_norm: 5.0
  warm_start_teacher_fraction: 1.0
  warm_start_teacher_fraction_decay: 0.5
  warm_start_log_std: -2.0
  warm_start_critic_updates: 200
  warm_start_from: null
  actor_lr_scale: 0.1
  checkpoint_every_frames: 2_000_000
