# `python -m dobnet_trl.evaluate +method=NAME disturbance=SCENARIO [checkpoint=PATH] episodes=E seed=S out=FILE.json`
# Only what an evaluation reads: the vehicle (env), the disturbance and the method (+method=). It does not inherit
# the training config: a learned method's network and training settings come from its checkpoint.
defaults:
  - evaluate_schema    # the types of these keys (dobnet_trl/schema.py); the values are below
  - env: auv
  - disturbance: large
  - _self_

threads: 1           # torch threads (the published metrics were computed with 1; config.yaml says why)
checkpoint: null     # learned methods: a .pt from train; default pretrained/{method}-{small|large}.pt
episodes: 100        # one episode per environment, all in one seeded batch: identical across methods
seed: 1000           # evaluation seed (training uses other seeds): fixes initial states and disturbances
out: null            # metrics JSON (an .npz of trajectories is written beside it); never overwritten ...
overwrite: false     # ... unless overwrite=true
oracle: null         # path of the trajopt JSON on the same realisations -> median_ratio_to_oracle
save_arrays: true
# Evaluation-time perturbations (dobnet_trl/envs/perturb.py, docs/guide/robustness.md): the simulated vehicle, sensors and
# sea differ from what the controllers were built or trained for; the controllers keep their nominal model.
perturb:
  mass_scale: 1.0        # mass and added mass x this
  drag_scale: 1.0        # linear and quadratic drag x this
  thrust_scale: 1.0      # the real thrust limit x this (the controllers still believe u_max)
  amplitude_scale: 1.0   # every disturbance sample x this
  position_noise: 0.0    # std of the position the controller reads [m]
  velocity_noise: 0.0    # std of the velocity it reads [m/s]
  delay_steps: 0         # the controller reads the state of this many control periods ago

hydra:
  help:
    app_name: dobnet_trl.evaluate
    header: |-
      == ${hydra.help.app_name} ==
      One method on seeded disturbance realisations, identical for every method with the same disturbance,
      episodes and seed. Writes the metrics JSON (out=) and the trajectories beside it (.npz); prints one line.
      Usage: python -m dobnet_trl.evaluate +method=NAME disturbance=SCENARIO [disturbance.path=FILE.csv]
             [checkpoint=PATH] episodes=E seed=S out=FILE.json [oracle=TRAJOPT.json] [overwrite=true]
      Options (this command's own):
        +method=NAME         required: rise dobc predictive_mpc a2c hwa2c_x hwa2c_xu ra2c_x ra2c_xu dobnet_n3 dobnet_n64 trajopt
        disturbance=NAME     small | large | collected | recorded (+ disturbance.path=FILE.csv) | ...
        checkpoint=PATH      learned methods only: a .pt, or a run folder (its final.pt, else its latest
                             checkpoint); default pretrained/{method}-{small|large}.pt
        episodes=E           episodes, all in one seeded batch (default 100)
        seed=S               evaluation seed: initial states and disturbances (default 1000)
        out=FILE.json        metrics JSON; FILE.npz is written beside it (save_arrays=false: not)
        overwrite=true       replace an existing out= and its .npz (refused otherwise, before the run)
        oracle=FILE.json     the trajopt JSON of the same realisations -> median_ratio_to_oracle
        threads=N            torch threads (default 1)
        perturb.KEY=V        the simulated vehicle differs from the controller's model: mass_scale, drag_scale,
                             thrust_scale, amplitude_scale, position_noise, velocity_noise, delay_steps
                             (docs/guide/robustness.md)
      Any other key can be overridden too (key=value), e.g. env.u_max or method.* gains.
    footer: |-
      All eleven methods and the figures: python -m dobnet_trl.compare --help
    # CleanRL-style short help: the options that matter (header), the groups, and where the full config is; hydra's
    # default template would dump every key (150+ lines)
    template: |-
      ${hydra.help.header}

      == Configuration groups (group=option) ==
      $APP_CONFIG_GROUPS

      Every key with its value: python -m ${hydra.help.app_name} +method=NAME --cfg job  (any key=value overrides it)
      ${hydra.help.footer}
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  output_subdir: null
  job:
    name: evaluate          # as under python -m dobnet_trl.evaluate, also for the dobnet-evaluate command
    chdir: false
