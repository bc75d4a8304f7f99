# The project's "collected disturbances": measured waves + measured turbulence, each replayed from its own
# seeded random offset per episode and summed (the paper's tank record is not public; see README).
name: collected
kind: collected
sources:
  - {path: "builtin:waves.csv", scale: 1.0, remove_mean: false}
  - {path: "builtin:turbulence.csv", scale: 1.0, remove_mean: false}
