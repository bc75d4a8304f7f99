# All eleven methods x {small, large} x 3 seeds, in parallel on this machine (joblib).
#   python -m dobnet_trl.train --config-dir sweeps --config-name all_methods
# On a SLURM cluster, unchanged: add  hydra/launcher=submitit_slurm  (+ hydra.launcher.partition=...);
# hydra/launcher=submitit_local runs the same code path as local subprocesses.
# Anything on the command line overrides the grid below (e.g. +method=a2c,dobnet_n64 seed=0).
defaults:
  - config
  - override hydra/launcher: joblib
  - _self_

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      +method: rise,dobc,a2c,hwa2c_x,hwa2c_xu,ra2c_x,ra2c_xu,dobnet_n3,dobnet_n64,trajopt,predictive_mpc
      disturbance: small,large
      seed: 0,1,2
  sweep:
    dir: multirun/${hydra.job.config_name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${method.name}-${disturbance.name}-s${seed}
