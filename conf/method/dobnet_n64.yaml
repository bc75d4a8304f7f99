# DOB-Net (section IV.C), disturbance-estimate embedding size n = 64: observer GRU on [x_t, u_{t-1}] -> two FC
# layers -> "dhat_embedding" -> GRU -> "disturbance_dynamics" h_t; controller on [h_t, x_t];
# critic V(x_t, u_{t-1}, h_{t-1}).
name: dobnet_n64
kind: learned
arch: dobnet
inputs: [observation, prev_action]
embedding_size: 64
hidden_size: 64           # both GRUs' hidden size and the MLP width
mlp_depth: 2              # hidden layers of the controller head and of the critic
distribution: normal      # normal (tanh-bounded mean, env clips) | tanh_normal (dobnet_trl/models/networks.py)
loc_bound: null           # tanh_normal only: bound of the pre-tanh mean (null: unbounded)
init_log_std: 0.0         # initial log std, in thrust-limit units (1.0 = u_max)
