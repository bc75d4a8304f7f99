# Hyperparameter search for DOB-Net (n = 64) with hydra's optuna sweeper: maximises the value train() returns
# (mean episode reward of the last episodes). Needs the optional extra:  pip install -e ".[sweep]"
#   python -m dobnet_trl.train --config-dir sweeps --config-name optuna_dobnet
defaults:
  - config
  - override hydra/sweeper: optuna
  - override hydra/launcher: joblib
  - _self_

train:
  total_frames: 5_000_000     # a short budget per trial

hydra:
  mode: MULTIRUN
  sweeper:
    direction: maximize
    study_name: dobnet_n64
    n_trials: 20
    n_jobs: 2
    sampler:
      seed: 0
    params:
      +method: dobnet_n64
      train.lr: tag(log, interval(1e-4, 3e-3))
      train.entropy_coeff: tag(log, interval(1e-4, 3e-2))
      train.critic_coeff: interval(0.25, 1.0)
  sweep:
    dir: multirun/${hydra.job.config_name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
