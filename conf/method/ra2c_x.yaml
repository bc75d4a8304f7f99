# Recurrent A2C: a GRU on x_t (paper (f)); critic V(x_t, h_{t-1}).
name: ra2c_x
kind: learned
arch: recurrent
inputs: [observation]
hidden_size: 64           # GRU hidden size and MLP width
mlp_depth: 2
distribution: normal      # normal (tanh-bounded mean, env clips) | tanh_normal (dobnet_trl/models/networks.py)
loc_bound: null           # tanh_normal only: bound of the pre-tanh mean (null: unbounded)
init_log_std: 0.0         # initial log std, in thrust-limit units (1.0 = u_max)
