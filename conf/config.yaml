# dobnet-trl: root config. `python -m dobnet_trl.train +method=NAME` (methods: conf/method/).
# Every hyperparameter is here or in a group file; `python -m dobnet_trl.train --help` lists the groups.
defaults:
  - env: auv
  - disturbance: large
  - collector: single
  - logger: wandb
  - _self_

seed: 0
threads: 1            # torch intra-op threads; 1 is fastest on 2 cores (shared/design/torchrl-notes.md)

train:
  total_frames: 50_000_000      # paper: 16 agents x 43.4 h of 0.05 s steps ~= 50 M frames
  frames_per_env: 20            # rollout length per update (paper: 20-step k-step returns)
  gamma: 0.99
  gae_lambda: 1.0               # lambda = 1: exactly Algorithm 1's k-step returns
  lr: 7.0e-4
  optimizer: rmsprop            # paper: RMSprop
  rmsprop_alpha: 0.99
  rmsprop_eps: 1.0e-5
  max_grad_norm: 0.5
  entropy_coeff: 0.01
  critic_coeff: 0.5
  loss_critic_type: l2
  normalize_advantage: false
  checkpoint_every_frames: 2_000_000
  resume: null
  progress_bar: true
  log_every_updates: 50
