# `python -m dobnet_trl.compare disturbance=large episodes=100 seed=1000 out_dir=results/large`
# Every method through conf/evaluate.yaml; like it, this config does not inherit the training config.
defaults:
  - env_schema@env       # the types of the env and perturb sections (dobnet_trl/schema.py); the values are below
  - perturb_schema@perturb
  - env: auv
  - disturbance: large
  - _self_

threads: 1              # torch threads for every evaluation (as evaluate.yaml)

methods: [rise, dobc, a2c, hwa2c_x, hwa2c_xu, ra2c_x, ra2c_xu, dobnet_n3, dobnet_n64, predictive_mpc, trajopt]
episodes: 100
seed: 1000              # evaluation realisations (same for every method)
out_dir: results/${disturbance.name}
checkpoint_dir: null    # default: pretrained/
overwrite: false        # reuse existing per-method JSONs unless true
example_episode: 0      # the episode drawn in the 3-D and observer figures
boxplot_log: false      # a log distance axis in distance_boxplot.png (on small the distances span decades)
extra_overrides: []     # passed to every evaluate call
progress_bar: true      # a bar over the methods with an ETA (stderr); the oracle runs first and is the slowest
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
    app_name: dobnet_trl.compare
    header: |-
      == ${hydra.help.app_name} ==
      The paper's comparison: every method on the same realisations, one table (printed, and table.md), the
      figures and summary.json in out_dir; one metrics JSON + .npz per method.
      Usage: python -m dobnet_trl.compare disturbance=SCENARIO episodes=E seed=S out_dir=DIR [overwrite=true]
      Options (this command's own):
        disturbance=NAME     small | large | collected | recorded (+ disturbance.path=FILE.csv)
        episodes=E           episodes per method (default 100)
        seed=S               evaluation seed (default 1000)
        out_dir=DIR          results folder (default results/<disturbance>)
        methods=[a,b,...]    subset of methods (default all eleven; trajopt runs first)
        checkpoint_dir=DIR   where {method}-{small|large}.pt are read (default pretrained/)
        overwrite=true       recompute and replace. Without it a method's JSON/npz in out_dir is reused only
                             if its method, disturbance, episodes, seed and realisation hash (and checkpoint
                             hash, when recorded) match; any other existing result is refused before anything runs
        example_episode=K    the episode drawn in the 3-D and observer figures (default 0)
        boxplot_log=true     a log distance axis in the box plot (useful on small)
        extra_overrides=[..] passed to every evaluate call
        perturb.KEY=V        every method on a perturbed vehicle (docs/guide/robustness.md; evaluate --help)
    footer: |-
      One method: python -m dobnet_trl.evaluate --help
    # CleanRL-style short help: the options that matter (header), the groups, and where the full config is; hydra's
    # default template would dump every key (150+ lines)
    template: |-
      ${hydra.help.header}

      == Configuration groups (group=option) ==
      $APP_CONFIG_GROUPS

      Every key with its value: python -m ${hydra.help.app_name} --cfg job  (any key=value overrides it)
      ${hydra.help.footer}
  run:
    dir: outputs/compare/${now:%Y-%m-%d_%H-%M-%S}
  output_subdir: null
  job:
    name: compare          # as under python -m dobnet_trl.compare, also for the dobnet-compare command
    chdir: false
