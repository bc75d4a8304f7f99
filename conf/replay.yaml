# `python -m dobnet_trl.replay +method=NAME [checkpoint=PATH] disturbance=SCENARIO seed=S out=FILE.gif|.mp4`
defaults:
  - config
  - perturb_schema@perturb   # the types of perturb.* (dobnet_trl/schema.py); the values are below
  - _self_

checkpoint: null     # learned methods: a .pt from train, or its run folder; default pretrained/{method}-{small|large}.pt
seed: 1000           # evaluation seed: with the same episodes, the very episodes `evaluate` scores
episodes: 1          # the episode is drawn from a seeded batch of this many, as evaluate draws them ...
episode: 0           # ... and this one is shown (episodes=100 episode=K: episode K of `evaluate episodes=100`)
out: null            # FILE.gif (pillow) or FILE.mp4 (needs ffmpeg); never overwritten ...
overwrite: false     # ... unless overwrite=true
fps: null            # frames per second of the animation; null: real time (1 / (env.dt * stride))
stride: 1            # draw every stride-th step (the last state is always drawn)
dpi: 80              # figure resolution: 9 x 4.5 in, so 720 x 360 pixels at 80
progress_bar: true   # drawing the frames takes about a minute: a bar with an ETA (stderr)
# Evaluation-time perturbations, as evaluate's (dobnet_trl/envs/perturb.py, docs/guide/robustness.md): watch a controller
# on a vehicle, sensors or sea that differ from its model; the drawn path is the true one.
perturb:
  mass_scale: 1.0
  drag_scale: 1.0
  thrust_scale: 1.0
  amplitude_scale: 1.0
  position_noise: 0.0
  velocity_noise: 0.0
  delay_steps: 0

hydra:
  help:
    app_name: dobnet_trl.replay
    header: |-
      == ${hydra.help.app_name} ==
      Watch a method hold station: one seeded episode as an animation of the vehicle, its target, the
      disturbance and thrust vectors and the distance over time (RL Zoo's `enjoy`).
      Usage: python -m dobnet_trl.replay +method=NAME [checkpoint=PATH] disturbance=SCENARIO seed=S
             out=FILE.gif|FILE.mp4 [episodes=E episode=K] [overwrite=true]
      Options (this command's own):
        +method=NAME         required: rise dobc predictive_mpc trajopt a2c hwa2c_x hwa2c_xu ra2c_x ra2c_xu
                             dobnet_n3 dobnet_n64
        checkpoint=PATH      learned methods only: a .pt, or a run folder (its final.pt, else its latest
                             checkpoint); default: the shipped pretrained/{method}-{small|large}.pt
        disturbance=NAME     small | large | collected | recorded (+ disturbance.path=FILE.csv) | ...
        seed=S               evaluation seed (default 1000, as evaluate)
        episodes=E episode=K show episode K of a seeded batch of E (default 1 and 0): the same episode as
                             `evaluate episodes=E seed=S` scores as its K-th
        out=FILE.gif         the animation: .gif (pillow) or .mp4 (needs the ffmpeg program)
        overwrite=true       replace an existing out= (refused otherwise, before the run)
        fps=F stride=N dpi=D playback rate (default real time), every N-th step, resolution (default 80)
        env.max_steps=T      a shorter episode (e.g. a quick look)
        perturb.KEY=V        a perturbed vehicle, sensors or sea (evaluate --help; docs/guide/robustness.md)
    footer: |-
      Scores over many episodes: python -m dobnet_trl.evaluate --help
    # CleanRL-style short help: the options that matter (header), the groups, and where the full config is; hydra's
    # default template would dump every key (150+ lines)
    template: |-
      ${hydra.help.header}

      == Configuration groups (group=option) ==
      $APP_CONFIG_GROUPS

      Every key with its value: python -m ${hydra.help.app_name} +method=NAME --cfg job  (any key=value overrides it)
      ${hydra.help.footer}
  run:
    dir: outputs/replay/${now:%Y-%m-%d_%H-%M-%S}
  output_subdir: null
  job:
    name: replay          # as under python -m dobnet_trl.replay, also for the dobnet-replay command
    chdir: false
