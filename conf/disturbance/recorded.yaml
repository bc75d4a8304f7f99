# Replay of a force record: CSV with header time_s,fx_N,fy_N,fz_N (any sample rate, time strictly increasing),
# linearly interpolated to the integrator's stage times; each episode starts at a seeded random offset.
name: recorded
kind: recorded
path: ???                   # required: disturbance.path=FILE.csv
scale: 1.0                  # multiply the record by this factor
remove_mean: false          # subtract the record's mean force
