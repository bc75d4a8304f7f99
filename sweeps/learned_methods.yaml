# The seven learned methods x {small, large} x 3 seeds (the paper's training-curve figure), joblib launcher.
#   python -m dobnet_trl.train --config-dir sweeps --config-name learned_methods
defaults:
  - config
  - override hydra/launcher: joblib
  - _self_

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      +method: a2c,hwa2c_x,hwa2c_xu,ra2c_x,ra2c_xu,dobnet_n3,dobnet_n64
      disturbance: small,large
      seed: 0,1,2
  sweep:
    dir: multirun/${hydra.job.config_name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${method.name}-${disturbance.name}-s${seed}
