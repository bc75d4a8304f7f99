# Irregular-wave forces derived from the NDBC buoy spectra (shared/data/real), shipped in dobnet_trl/data/
# by `python -m dobnet_trl.convert waves` (provenance: dobnet_trl/data/README.md). "builtin:" = that folder.
name: wave_spectrum
kind: recorded
path: builtin:waves.csv
scale: 1.0
remove_mean: false
