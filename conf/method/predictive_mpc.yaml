# Causal predictive MPC: the DOBC's corrected disturbance observer (dhat), an autoregressive predictor of d fitted
# online to the recent dhat window (batched least squares), receding-horizon box-iLQR on the predicted d
# (dobnet_trl/control/predictive.py; docs/design/predictive-mpc.md). Reads only the observation, its previous action and its state.
name: predictive_mpc
kind: classical
c: 10.0                    # observer gain [1/s] (as dobc.yaml)
observer_form: corrected
horizon: 40                # prediction / optimisation horizon H [steps] (40 = 2 s)
replan_every: 4            # re-solve every k steps (1 <= k <= horizon); the plan runs open loop in between
predictor:
  form: symmetric          # ar (least squares, p unknowns) | symmetric (undamped sinusoids, p/2 unknowns) | hold (last dhat)
  order: 6                 # AR order p (a sum of 3 sinusoids per axis is an exact order-6 recurrence)
  lag: 4                   # lag spacing of the AR terms [steps] (4 = 0.2 s: conditions the fit)
  window: 120              # fitted dhat window [steps] (120 = 6 s)
  ridge: 1.0e-6            # relative ridge on the normal equations
  warmup_steps: 10         # ignore the observer's start transient (dhat_0 = 0) for this many steps
  deconvolve: true         # undo the observer's first-order lag on the forecast (predicts d, not dhat)
  bound: 3.0               # clip the forecast to +-bound * u_max
mpc:
  max_iter: 6              # iLQR iterations per re-plan (warm-started from the shifted previous plan)
  ftol: 1.0e-10
  terminal_weight: 1.0     # Q_f = terminal_weight * Q at the end of the horizon
