# The project's "collected disturbances": measured waves + measured turbulence, each replayed from its own
# seeded random offset per episode and summed (the paper's tank record is not public; see docs/guide/model.md).
# Per-episode peak max_i|d_i|/u_max: median 1.17, interquartile 0.87-1.70, 64 % of episodes above u_max
# (dobnet_trl/data/README.md). Both records are zero-mean already, hence remove_mean: false.
name: collected
kind: collected
sources:
  - {path: "builtin:waves.csv", scale: 1.0, remove_mean: false}
  - {path: "builtin:turbulence.csv", scale: 1.0, remove_mean: false}
