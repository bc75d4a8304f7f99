# Simulated AUV (3-DOF translation, orientation held). Numbers and sources: docs/design/physics.md; (estimate) = engineering estimate.
num_envs: 64                # batched vehicles per process (the default recipe's; preset=a2c: 256; preset=paper: 16)
device: cpu                 # any torch device; "cuda" runs the env, collector and loss on the GPU
dt: 0.05                    # control period [s] (paper)
substeps: 1                 # RK4 sub-steps per control period
max_steps: 200              # episode length (paper: 200 steps = 10 s), truncation
sim_dtype: float32          # dtype of the integrated state (float64 for verification); observations are float32
u_max: [120.0, 120.0, 120.0]            # per-axis thrust limit [N] (paper)
mass: 60.0                               # rigid-body mass [kg] (paper)
added_mass: [30.0, 30.0, 80.0]           # [kg] (estimate, open-frame ROV ratios) -> M = diag(90, 90, 140)
linear_drag: [15.0, 15.0, 40.0]          # Dl [N s/m] (estimate)
water_density: 1025.0                    # rho [kg/m^3]
drag_coefficient: [1.0, 1.0, 1.2]        # Cd (estimate)
projected_area: [0.2, 0.2, 0.64]         # [m^2] from the 0.8 x 0.8 x 0.25 m envelope
restoring_force: [0.0, 0.0, 0.0]         # g(q) [N]; neutrally buoyant
init_position_range: 1.0                 # q0 - q_target ~ U(-r, r)^3 [m] (estimate)
init_velocity_range: 0.5                 # qdot0 ~ U(-r, r)^3 [m/s] (estimate)
terminate_distance: null                 # optional termination when |q - q_target| exceeds this [m]
state_cost: [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]   # diag(Q) (estimate)
action_cost: [1.0e-7, 1.0e-7, 1.0e-7]        # diag(R) [N^-2] (estimate)
history_length: 10          # CatFrames window for HWA2C (paper: 10 steps = 0.5 s)
