# Sum of three sinusoids per axis; realised episode peak |d| in [1.3, 1.5] x u_max (paper: "large").
name: large
kind: sinusoid
num_components: 3
weight_range: [0.2, 1.0]     # raw component weights w_k ~ U(.)
period_range: [3.0, 10.0]    # T_k ~ U(.) [s]; 3-10 s puts the feedback baselines at the paper's scale (docs/design/physics.md)
peak_ratio_range: [1.3, 1.5] # kappa ~ U(.), peak |d_i| over the episode = kappa * u_max_i
peak_grid_dt: null           # null: peak exact on the episode table (the samples the integrator reads); 0.005 also bounds the continuous peak (5x slower resets)
bias: 0.0                    # training option: constant offset per episode and axis, U(-b, b) x u_max, on top of the sinusoids
