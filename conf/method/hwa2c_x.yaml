# History-window A2C on the last 10 states (paper (d)); window: env.history_length (CatFrames).
name: hwa2c_x
kind: learned
arch: mlp
inputs: [observation_history]
hidden_size: 64
mlp_depth: 2
distribution: normal      # normal (tanh-bounded mean, env clips) | tanh_normal (dobnet_trl/models/networks.py)
loc_bound: null           # tanh_normal only: bound of the pre-tanh mean (null: unbounded)
init_log_std: 0.0         # initial log std, in thrust-limit units (1.0 = u_max)
