#!/usr/bin/env bash
# Retrain the earlier single-seed models of the A2C recipe (preset=a2c, seed 0): pretrained/a2c-recipe/
# {method}-{scenario}.pt and its training curve pretrained/a2c-recipe/curves/{method}-{scenario}.csv
# (python -m dobnet_trl.compare checkpoint_dir=pretrained/a2c-recipe evaluates them). The shipped models,
# pretrained/{method}-{scenario}.pt, come from scripts/reproduce.py (3 seeds of the default recipe).
# Usage: scripts/train_pretrained.sh FRAMES METHOD:SCENARIO [METHOD:SCENARIO ...]
# Each run lives in runs/a2c-recipe/{method}-{scenario}/ (csv logger, so that the curve can be plotted without
# wandb); a run that was interrupted is resumed from its last checkpoint (train.resume), never restarted over it.
set -euo pipefail
cd "$(dirname "$0")/.."
frames=$1; shift
out=pretrained/a2c-recipe
mkdir -p "$out/curves" runs/a2c-recipe
for spec in "$@"; do
  method=${spec%%:*}; scenario=${spec##*:}
  run="runs/a2c-recipe/${method}-${scenario}"
  args=(+method="$method" disturbance="$scenario" preset=a2c seed=0 train.total_frames="$frames" logger=csv
        train.progress_bar=false hydra.run.dir="$run")
  if ls "$run"/checkpoint_*.pt >/dev/null 2>&1 && [ ! -f "$run/final.pt" ]; then
    args+=(train.resume="$run")
  fi
  if [ ! -f "$run/final.pt" ]; then
    python -m dobnet_trl.train "${args[@]}" > "$run.log" 2>&1
  fi
  cp "$run/final.pt" "$out/${method}-${scenario}.pt"
  curve=$(find "$run" -name episode_reward.csv | head -1)
  [ -n "$curve" ] && cp "$curve" "$out/curves/${method}-${scenario}.csv"
  echo "$(date -u +%FT%TZ) ${method}-${scenario}: ${frames} frames done"
done
