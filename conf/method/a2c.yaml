# A2C: MLP policy and critic on the current state x_t (paper (c)).
name: a2c
kind: learned
arch: mlp                 # mlp | recurrent | dobnet (dobnet_trl/models/networks.py)
inputs: [observation]
hidden_size: 64
mlp_depth: 2              # hidden layers of the policy head and of the critic
distribution: normal      # normal (tanh-bounded mean, env clips) | tanh_normal (dobnet_trl/models/networks.py)
loc_bound: null           # tanh_normal only: bound of the pre-tanh mean (null: unbounded)
init_log_std: 0.0         # initial log std, in thrust-limit units (1.0 = u_max)
