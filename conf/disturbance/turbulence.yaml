# Turbulent-current forces derived from the Admiralty Inlet ADV record (shared/data/real), shipped in
# dobnet_trl/data/ by `python -m dobnet_trl.convert turbulence` (mean current removed by default).
name: turbulence
kind: recorded
path: builtin:turbulence.csv
scale: 1.0
remove_mean: false
