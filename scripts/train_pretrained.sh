#!/usr/bin/env bash
# Train the shipped models: pretrained/{method}-{scenario}.pt (+ its training curve under pretrained/curves/).
# Usage: scripts/train_pretrained.sh FRAMES METHOD:SCENARIO [METHOD:SCENARIO ...]
# Each run lives in runs/{method}-{scenario}/ (csv logger, so that the curve can be plotted without wandb);
# a run that was interrupted is resumed from its last checkpoint (train.resume), never restarted over it.
set -euo pipefail
cd "$(dirname "$0")/.."
frames=$1; shift
mkdir -p pretrained/curves runs
for spec in "$@"; do
  method=${spec%%:*}; scenario=${spec##*:}
  run="runs/${method}-${scenario}"
  args=(+method="$method" disturbance="$scenario" seed=0 train.total_frames="$frames" logger=csv
        train.progress_bar=false hydra.run.dir="$run")
  if ls "$run"/checkpoint_*.pt >/dev/null 2>&1 && [ ! -f "$run/final.pt" ]; then
    args+=(train.resume="$run")
  fi
  if [ ! -f "$run/final.pt" ]; then
    python -m dobnet_trl.train "${args[@]}" > "runs/${method}-${scenario}.log" 2>&1
  fi
  cp "$run/final.pt" "pretrained/${method}-${scenario}.pt"
  curve=$(find "$run" -name episode_reward.csv | head -1)
  [ -n "$curve" ] && cp "$curve" "pretrained/curves/${method}-${scenario}.csv"
  echo "$(date -u +%FT%TZ) ${method}-${scenario}: ${frames} frames done"
done
