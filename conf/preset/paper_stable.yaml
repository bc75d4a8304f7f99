# @package _global_
# The paper's A2C at its 16 agents (preset=paper, every paper hyperparameter unchanged) plus the stabiliser that
# keeps it from collapsing here (docs/training-recipe.md, "Stability at the paper's 16 environments"). Measured on
# DOB-Net n=64, `large`, seeds 0-2 in one population (python scripts/study.py stability --extra
# train.actor_lr_scale=0.1): 0.541/0.542/0.549 m at 2 M frames, 0.232-0.242 m at 12 M, every checkpoint within
# 1.2x of the best so far; without the actor's 0.1 x rate (the other four keys alone) seed 0 collapsed from
# 0.25 to 9.3 m at 9.4 M frames and seed 2 swung 0.24 -> 2.2 m.
defaults:
  - paper
train:
  normalize_advantage: true               # standardised advantages per batch
  clip_grad: separate                     # the critic's value-error gradient no longer shrinks the policy's clip share
  lr_schedule: linear                     # annealed to 0 at total_frames
  critic_preview_steps: [0, 5, 10, 20, 40]  # asymmetric critic: the true d ahead (training only; the actor is causal)
  actor_lr_scale: 0.1                     # the actor at 0.1 x the paper's 7e-4 (the critic keeps 7e-4)
