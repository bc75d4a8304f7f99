# @package _global_
# The paper's A2C at its 16 agents (preset=paper, every paper hyperparameter unchanged) plus the stabiliser that
# keeps it from collapsing here (docs/experiments/training-recipe-study.md, "Stability at the paper's 16 environments"). Measured on
# DOB-Net n=64, `large`, seeds 0-2 in one population (python scripts/study.py stability), 50 M frames each:
# - actor at 0.05 x (this preset): no collapse, 0.61-0.83 m at 2 M -> 0.200-0.210 m at best; after 10 M the worst
#   checkpoint was 1.35x / 1.28x / 1.34x of its seed's best: the 2x stability test passed on all three seeds;
# - actor at 0.1 x: best 0.185-0.188 m, but 1.67x / 2.06x / 1.71x (seed 1 failed the test by one checkpoint);
# - the paper's actor rate (the other four keys alone): seed 0 collapsed from 0.25 to 9.3 m at 9.4 M frames and
#   seed 2 swung 0.24 -> 2.2 m.
defaults:
  - paper
train:
  normalize_advantage: true               # standardised advantages per batch
  clip_grad: separate                     # the critic's value-error gradient no longer shrinks the policy's clip share
  lr_schedule: linear                     # annealed to 0 at total_frames
  critic_preview_steps: [0, 5, 10, 20, 40]  # asymmetric critic: the true d ahead (training only; the actor is causal)
  actor_lr_scale: 0.05                    # the actor at 0.05 x the paper's 7e-4 (the critic keeps 7e-4)
