# Irregular-wave forces from the NDBC buoy spectra (dobnet_trl/data/README.md), shipped in dobnet_trl/data/ by
# `python -m dobnet_trl.convert waves` (h = 8 m, z = -1.5 m, 24 sea states x 100 s; provenance, exact command
# and statistics: dobnet_trl/data/README.md). "builtin:" = that folder. Per-episode peak max_i|d_i|/u_max:
# median 1.15, interquartile 0.89-1.68 (mostly heave). The record is zero-mean already.
name: wave_spectrum
kind: recorded
path: builtin:waves.csv
scale: 1.0
remove_mean: false
