# `python -m dobnet_trl.compare disturbance=large episodes=100 seed=1000 out_dir=results/large`
defaults:
  - config
  - _self_

methods: [rise, dobc, a2c, hwa2c_x, hwa2c_xu, ra2c_x, ra2c_xu, dobnet_n3, dobnet_n64, predictive_mpc, trajopt]
episodes: 100
seed: 1000              # evaluation realisations (same for every method)
out_dir: results/${disturbance.name}
checkpoint_dir: null    # default: pretrained/
overwrite: false        # reuse existing per-method JSONs unless true
example_episode: 0      # the episode drawn in the 3-D and observer figures
extra_overrides: []     # passed to every evaluate call

hydra:
  run:
    dir: outputs/compare/${now:%Y-%m-%d_%H-%M-%S}
  output_subdir: null
  job:
    chdir: false
