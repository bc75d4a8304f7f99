# Turbulent-current forces from the Admiralty Inlet ADV record (dobnet_trl/data/README.md), shipped in dobnet_trl/data/
# by `python -m dobnet_trl.convert turbulence` (1 Hz low pass; the mean force of the 0.92 m/s current, -102 N
# in x, is removed: see dobnet_trl/data/README.md). Physical, unscaled: rms 10/16/5 N, per-episode peak
# max_i|d_i|/u_max median 0.28 (never exceeds u_max on its own; raise `scale` for a harder test).
name: turbulence
kind: recorded
path: builtin:turbulence.csv
scale: 1.0
remove_mean: false
