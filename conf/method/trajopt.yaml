# Trajectory optimisation with full knowledge of the episode's disturbance (the ideal case, paper V.A):
# min sum x'Qx + u'Ru + x_T'Qx_T (the reward's cost, undiscounted) over |u| <= u_max through the env's own RK4
# in float64, batched over episodes and axes. See dobnet_trl/control/trajopt.py and physics-reference.md section 5.
name: trajopt
kind: oracle
mode: full             # full (whole episode, open loop) | mpc (receding horizon, perfect preview over `horizon`)
solver: ilqr           # ilqr (batched box-constrained iLQR, default: fastest, monotone) | lbfgsb (scipy, cross-check)
max_iter: 200          # solver iterations (ilqr stops earlier once every block has converged)
ftol: 1.0e-12          # ilqr: a block is converged when an accepted step lowers its cost by less than this (relative)
polish_iter: 0         # > 0: that many L-BFGS-B iterations after ilqr (cross-check of the optimum)
warm_start: dobc       # dobc | rise | zero | best (per axis the cheapest of the three)
round_controls: true   # hand back float32-representable controls (the env's action dtype): exact replay
horizon: 20            # mpc: preview / optimisation horizon [steps]
replan_every: 1        # mpc: re-solve every k steps from the true state (1 <= k <= horizon)
mpc:
  max_iter: 30         # ilqr iterations per re-plan (warm-started from the shifted previous plan)
  ftol: 1.0e-10
  terminal_weight: 1.0 # Q_f = terminal_weight * Q at the end of a preview window (the episode end uses Q)
