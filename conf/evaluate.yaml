# `python -m dobnet_trl.evaluate +method=NAME disturbance=SCENARIO [checkpoint=PATH] episodes=E seed=S out=FILE.json`
defaults:
  - config
  - _self_

checkpoint: null     # learned methods: a .pt from train; default pretrained/{method}-{small|large}.pt
episodes: 100        # one episode per environment, all in one seeded batch: identical across methods
seed: 1000           # evaluation seed (training uses other seeds): fixes initial states and disturbances
out: null            # metrics JSON (an .npz of trajectories is written beside it); never overwritten ...
overwrite: false     # ... unless overwrite=true
oracle: null         # path of the trajopt JSON on the same realisations -> median_ratio_to_oracle
save_arrays: true

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  output_subdir: null
  job:
    chdir: false
