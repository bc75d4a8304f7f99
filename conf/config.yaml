# dobnet-trl: root config. `python -m dobnet_trl.train +method=NAME` (methods: conf/method/).
# Every hyperparameter is here or in a group file; `python -m dobnet_trl.train --help` lists the groups.
defaults:
  - env_schema@env     # the types of the env and train sections (dobnet_trl/schema.py); the values are below
  - train_schema@train
  - env: auv
  - disturbance: large
  - collector: single
  - logger: wandb
  - _self_
  - preset: null      # preset=paper: the paper's exact setting (conf/preset/)

seed: 0
# torch intra-op threads: an integer, or auto = 1 below 256 envs, else every core this process may use. Measured on
# 2 cores, dobnet_n64: on an otherwise idle machine 2 threads are 1.3-1.5x faster at 256 envs and 1.6x at 1024 (no
# gain at 16); with one other busy process they are 4x SLOWER (256 envs: 11.5 k vs 44.4 k frames/s). Hence 1, which
# evaluate, compare and the parallel sweeps also use (the published metrics were computed with it).
threads: 1

# The paper's 16 parallel agents (conf/env/auv.yaml's 64 is the presets' count: ppo, warm_mpc, distill).
env:
  num_envs: 16

# The default recipe is pure RL, as the paper trains DOB-Net: PPO from scratch, no teacher and no model
# (docs/guide/training-recipe.md; measured in results/study/rl/table.md). Privileged simulator information enters only
# where the deployed actor never reads it: the asymmetric critic's disturbance preview and the auxiliary loss that
# fits the observer's embedding to the true disturbance. Distillation from the model-based predictive MPC (DAgger,
# the default before this one) is one key away: preset=distill. Other presets: preset=paper (the paper's A2C at
# 16 agents, 50 M frames), preset=paper_stable (the same + the stabiliser its 16 agents need here), preset=ppo
# (the earlier PPO recipe, 5 M frames), preset=a2c (this project's first A2C recipe), preset=warm_mpc (DAgger
# then gentle PPO).
train:
  total_frames: 50_000_000      # RL frames (after the warm start, if any): the paper's 16 agents x 43.4 h ~= 50 M
  frames_per_env: 20            # rollout length per update (paper: 20-step k-step returns)
  gamma: 0.99
  gae_lambda: 1.0               # lambda = 1: exactly Algorithm 1's k-step returns
  lr: 7.0e-4                    # the paper's (A2C, RMSprop); the actor's: x actor_lr_scale
  lr_schedule: linear           # constant (the paper's) | linear (to 0 at total_frames; without it PPO collapsed after 4.4 M)
  optimizer: rmsprop            # rmsprop (the paper's) | adam
  rmsprop_alpha: 0.99
  rmsprop_eps: 1.0e-5
  max_grad_norm: 0.5
  # joint: one global norm over actor + critic (paper/A2C); separate: per network. Measured: the critic's gradient
  # norm is 1e3-1e4, so under a joint clip the policy's share shrinks and jumps with it.
  clip_grad: separate
  # Critic output = value_scale x MLP: RMSprop moves each weight by ~lr per update, so an unscaled critic lags
  # the return scale (hundreds) for thousands of updates and the policy gradient is mostly baseline noise.
  # Measured (dobnet_n64, large, eval return): 256 envs/3 M frames: 1 -> -308, 10 -> -300, 100 -> -470;
  # 16 envs/0.72 M frames: 1 -> collapse (-8288), 10 -> -923, 100 -> -430 (preset=paper uses 100).
  value_scale: 100.0            # at 16 environments (preset=paper's); 10 at 64-256
  reward_scale: 1.0             # rewards x this before the returns (the critic's targets); logs stay unscaled
  # Divide the rewards by the running std of the discounted return (SB3's VecNormalize reward normalisation),
  # so the critic fits values of order 1 whatever the return scale; set train.value_scale=1 with it.
  normalize_return: false
  normalize_advantage: true     # standardise advantages per batch (not in the paper)
  entropy_coeff: 0.01           # preset=distill: 0 (the clone's std is warm_start_log_std; a bonus would widen it)
  critic_coeff: 0.5
  loss_critic_type: l2
  samples_mc_entropy: 1         # TanhNormal has no closed-form entropy: Monte-Carlo samples per step
  obs_scale: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]   # fixed input scales: x / obs_scale (m, m/s); forces / u_max
  # Asymmetric critic: V also reads the true disturbance d(t + k dt) for these k (u_max units, written by the env
  # in training only as "disturbance_preview"). The actor stays causal and is the same network; only the critic,
  # which exists only in training, knows the future push that explains most of a return's spread.
  critic_preview_steps: [0, 5, 10, 20, 40]
  algorithm: a2c                # a2c (the paper's Algorithm 1) | ppo (torchrl ClipPPOLoss, epochs over each batch)
  ppo_epochs: 4                 # ppo only: passes over each collected batch
  ppo_minibatches: 4            # ppo only: minibatches per pass, split over environments (whole sequences)
  ppo_clip: 0.2                 # ppo only: clip epsilon of the probability ratio
  # ppo only: KL-adaptive learning rate (legged_gym / rsl_rl): after each minibatch the rate is divided by 1.5
  # when the minibatch's approximate KL to the collecting policy exceeds 2 x desired_kl and multiplied by 1.5
  # below desired_kl / 2, within [1e-5, 1e-2]. null: off. Needs train.lr_schedule=constant (it replaces it).
  desired_kl: null
  # Training-only reward shaping: the critic's targets use r - distance_reward x |q_{t+1} - q_target| (m). The
  # paper's quadratic cost barely pays for the last centimetres (0.1 m costs 0.01 per step); a linear term pays
  # as much for 0.2 -> 0.1 m as for 1.1 -> 1.0 m, which is what the reported distance measures. Logged returns
  # and every evaluation keep the paper's reward. 0: the paper's reward.
  distance_reward: 0.0
  # Training-only precision term: the critic's targets also use r - precision_reward x (1 - exp(-|q_{t+1} -
  # q_target| / precision_scale)): about linear within precision_scale (m) of the target and flat beyond, so it
  # pays for the share of steps held close (the reported metric is a median distance), not for the far peaks the
  # quadratic cost already pays for. A cost, never a bonus: with env.terminate_distance an episode cut short
  # forgoes no reward for it. 0: off.
  precision_reward: 0.0
  precision_scale: 0.1
  # Training-only constant push: the training episodes' disturbances carry a constant offset per episode and axis,
  # U(-b, b) x u_max (disturbance.bias, set for the training env only; evaluations keep their scenario). A policy
  # that never met a steady push keeps a steady offset under one (the paper's sinusoids average to zero).
  disturbance_bias: 0.0
  # Training-only domain randomisation (docs/guide/robustness.md): every training episode, each vehicle draws its own
  # mass, drag and thrust-limit factors U(lo, hi) and sensors: a position- and a velocity-noise std U(0, max) and
  # a delay of 0..max control periods. The controllers' model and every evaluation keep the nominal vehicle
  # (evaluate's perturb.* tests them off it). Off: all ranges [1, 1], no noise, no delay.
  domain_randomization:
    mass_scale: [1.0, 1.0]      # e.g. [0.7, 1.3]
    drag_scale: [1.0, 1.0]
    thrust_scale: [1.0, 1.0]    # e.g. [0.6, 1.0]: a weakened thruster
    position_noise: 0.0         # the largest std [m]
    velocity_noise: 0.0         # the largest std [m/s]
    delay_steps: 0              # the largest delay [control periods]
    nominal_fraction: 0.0       # per vehicle and episode: P(nominal vehicle), and apart P(exact sensors)
  # DOB-Net only: an auxiliary loss that makes the observer's embedding ("dhat_embedding") a disturbance
  # estimate, the paper's premise: coeff x MSE(linear(embedding_t), d_t / u_max), d_t the true disturbance of the
  # step the action acts in (the simulator's ("next", "disturbance")). Training only: the deployed actor reads no
  # privileged input, and the linear read-out is not part of it. 0: off (the paper's A2C).
  aux_disturbance_coeff: 0.0
  # Imitation anchor during RL (dobnet_trl/training/anchor.py; Kickstarting, DAPG): the RL loss plus lambda x the
  # squared error (thrust-limit units) of the actor's deterministic action to a reference's, on the RL batch's
  # own states. RL after a clone trades the precision its reward barely pays for; the anchor keeps it.
  # lambda = anchor_coeff, decayed linearly to anchor_floor over anchor_decay_frames RL frames (0: constant).
  anchor_coeff: 0.0             # 0: off
  anchor_floor: 0.0
  anchor_decay_frames: 0
  anchor_teacher: null          # null: a frozen copy of the actor as RL starts (needs warm_start or warm_start_from)
                                # | predictive_mpc | dobc | rise: labels each visited state (model-based, as DAgger)
  # Where train.domain_randomization corrupts the sensors (noise, delay), the teacher of DAgger and of the anchor
  # reads the true state and the student its sensors: the labels say what to do, the student learns to infer it
  # (a privileged teacher, "learning by cheating"). false: the teacher reads the student's sensors. No effect without.
  teacher_true_state: true
  # Warm start (dobnet_trl/training/warm_start.py, docs/guide/training-recipe.md): DAgger from a causal classical teacher before RL.
  warm_start: null              # null: RL from scratch (pure RL) | predictive_mpc (preset=distill) | dobc | rise
  warm_start_rounds: 60         # DAgger rounds, each one episode (env.max_steps) per environment (40: 0.16 m on large)
  warm_start_epochs: 2          # passes over all rounds' data after each round
  warm_start_minibatch_envs: 16 # whole-episode sequences per gradient step
  warm_start_polish_epochs: 30  # after the last round: passes over all data, learning rate annealed to 0
  warm_start_lr: 1.0e-3         # Adam, actor only
  warm_start_max_grad_norm: 5.0 # gradient-norm clip of each cloning step
  warm_start_teacher_fraction: 1.0     # share of environments the teacher drives in round 1 ...
  warm_start_teacher_fraction_decay: 0.5   # ... times this per round (the student drives the rest)
  warm_start_log_std: -2.0      # the actor's log std (thrust-limit units) from the warm start on
  warm_start_critic_updates: 200   # first RL updates after a warm start: critic only (the actor keeps the clone)
  warm_start_from: null         # or a checkpoint: RL starts from its actor instead of a DAgger warm start
  warm_start_critic: false      # with warm_start_from an RL run's checkpoint: start from its critic too (fine-tuning)
  # with warm_start_from: the actor's log std (thrust-limit units) from the start on, in place of the source's.
  # An A2C run's std stays wide (paper_stable's seeds end at log std -0.5 on x, y and 0 on z: 0.6-1.0 u_max, its
  # actor rate limits how fast the std moves); a fine-tuning for precision can start narrower. null: the source's.
  warm_start_from_log_std: null
  # the actor's learning rate = train.lr x this (the critic's: train.lr). 0.05: the stabiliser the paper's 16-agent
  # A2C needs here (at 1 it collapsed, at 0.1 one seed swung 2x: docs/experiments/training-recipe-study.md). After a warm start
  # (preset=distill, warm_mpc) 0.1: at 1.0 PPO lost the clone (0.21 -> 0.70 m in 1.5 M frames on `large`)
  actor_lr_scale: 0.05
  checkpoint_every_frames: 2_000_000   # rounded up to whole rounds of episodes (num_envs * max_steps frames)
  # Population (dobnet_trl/training/population.py): K independent learners of the method in one process, each an
  # ordinary run's equal (its own weights, optimizer state, seed, env.num_envs vehicles, total_frames, advantage
  # normalisation and gradient clipping), evaluated in one call: one env of K x env.num_envs vehicles. Checkpoints
  # in <run dir>/learner_k/ (ordinary checkpoints: evaluate and export read them). benchmarks/population.py.
  learners: 1
  learners_seeds: null          # null: seed, seed + 1, ..., seed + K - 1; or a list of K seeds
  resume: null                  # a checkpoint .pt or a run folder (its final.pt / latest checkpoint)
  run_dir: null                 # null: hydra's run folder
  overwrite: false              # allow writing into a run folder that already holds checkpoints
  progress_bar: true
  video: false                  # at the end: each final checkpoint's seeded episode -> <run dir>/videos/*.gif (~30 s)
  log_every_updates: 50

hydra:
  job:
    name: train             # as under python -m dobnet_trl.train, also for the dobnet-train command
  # train writes .hydra/ itself, once the run folder checks passed (a refused run must not rewrite the record of
  # the run beside its checkpoints; a resumed run records the checkpoint's config): dobnet_trl.training.run_folder.write_hydra_files
  output_subdir: null
  help:
    app_name: dobnet_trl.train
    header: |-
      == ${hydra.help.app_name} ==
      Train a learned method of DOB-Net (Wang et al.) on the batched AUV environment. The default recipe is the
      paper's method: A2C by reinforcement learning, model-free (preset=paper_stable, docs/guide/training-recipe.md);
      preset=distill: DAgger from the model-based predictive MPC instead (docs/guide/warm-start.md).
      Usage: python -m dobnet_trl.train +method=NAME [key=value ...]
      Options that matter:
        +method=NAME             required: a2c hwa2c_x hwa2c_xu ra2c_x ra2c_xu dobnet_n3 dobnet_n64 (learned);
                                 rise dobc predictive_mpc trajopt have nothing to train: train runs their evaluation
        disturbance=NAME         large (default) | small | collected | recorded (+ disturbance.path=FILE.csv) | ...
        preset=NAME              paper | paper_stable | ppo | a2c | distill | warm_mpc (conf/preset/)
        seed=S                   fixes every random draw (default 0)
        env.num_envs=N           vehicles per learner (default 16, the paper's agents)
        train.total_frames=F     RL frames (default 50,000,000, the paper's)
        train.algorithm=a2c|ppo  the update (default a2c, the paper's Algorithm 1)
        train.lr=LR              learning rate (default 7e-4; the actor's: x train.actor_lr_scale, 0.05)
        train.learners=K         K seeds in one process (train.learners_seeds=[...]; docs/guide/population.md)
        train.warm_start=NAME    DAgger from a teacher before RL: predictive_mpc | dobc | rise (default none)
        train.resume=PATH        continue a run: its folder or a checkpoint (docs/guide/runs.md)
        logger=NAME              wandb (offline, the default) | csv | tensorboard | none
        hydra.run.dir=DIR        the run folder (default outputs/DATE/TIME)
    footer: |-
      Sweeps: python -m dobnet_trl.train --config-dir sweeps --config-name NAME -m  (see sweeps/README.md)
    # CleanRL-style short help: the options that matter (header), the groups, and where the full config is; hydra's
    # default template would dump every key (150+ lines)
    template: |-
      ${hydra.help.header}

      == Configuration groups (group=option) ==
      $APP_CONFIG_GROUPS

      Every key with its value: python -m ${hydra.help.app_name} +method=NAME --cfg job  (any key=value overrides it)
      ${hydra.help.footer}
