#!/usr/bin/env bash
# Evaluate every checkpoint of a training run on the comparison's realisations (disturbance=large, 100 episodes,
# seed 1000; ratio against results/large/trajopt.json): quality against frames (and, with the run's
# frames_per_s log, against wall-clock). One JSON per checkpoint in OUT_DIR; existing ones are kept.
#   bash scripts/eval_checkpoints.sh RUN_DIR OUT_DIR [EVERY_NTH]
set -euo pipefail
run="$1"; out="$2"; every="${3:-1}"
mkdir -p "$out"
i=0
for ckpt in "$run"/checkpoint_*.pt "$run"/final.pt; do
  [ -f "$ckpt" ] || continue
  i=$((i + 1))
  name="$(basename "$ckpt" .pt)"
  if [ "$name" != final ] && [ $(( (i - 1) % every )) -ne 0 ]; then continue; fi
  [ -f "$out/$name.json" ] && continue
  python -m dobnet_trl.evaluate +method=dobnet_n64 disturbance=large episodes=100 seed=1000 checkpoint="$ckpt" \
      oracle=results/large/trajopt.json out="$out/$name.json" save_arrays=false > /dev/null
done
python - "$out" <<'PY'
import glob, json, sys
for f in sorted(glob.glob(sys.argv[1] + "/*.json")):
    m = json.load(open(f))
    print(f"{f}: d(101-200) median {m['distance']['steps_101_200']['median']:.3f} m, converged radius "
          f"{m['converged_radius']['median']:.3f} m, return {m['return_mean']:.1f}, "
          f"ratio to oracle {m.get('median_ratio_to_oracle', float('nan')):.2f}")
PY
