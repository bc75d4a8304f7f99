# DOBC: Chen (2000) nonlinear disturbance observer on the nominal model + PD feedback with -dhat compensation,
# saturated ("considering control constraints"); optional Sun & Guo (2016) RBF model-uncertainty term.
# Equations: dobnet_trl/control/classical.py (docs/design/physics.md); paper section IV.A. Gains: number or [x, y, z].
name: dobc
kind: classical
observer_form: corrected   # corrected (exact low-pass of the one-step inverse dynamics) | paper (printed form)
c: 10.0                    # observer gain L = c I, p = c M_n qdot [1/s]; needs 0 < c dt < 2
wn: 3.0                    # PD natural frequency [rad/s]: Kp = wn^2, Kd = 2 zeta wn (per unit mass)
zeta: 1.0
nominal:                   # the controller's model: M_n = mass_scale M, D_n = drag_scale (Dl, Dq)
  mass_scale: 1.0
  drag_scale: 1.0
rbf:                       # Sun & Guo RBF network for the model residual (use with a mismatched nominal model)
  enabled: false
  num_centres: 9           # centres uniform in [-centre_range, centre_range] m/s on qdot_i (estimate)
  centre_range: 1.5
  width: 0.375             # sigma [m/s]
  lambda: null             # s = qdot + lambda q; null = wn (with zeta = 1 the PD law is -lambda qdot - wn s)
  gamma: 2.0               # adaptation gain (the reference's estimate 20 winds the weights up to ~160 in 10 s on `large`)
  sigma_w: 1.0e-3          # sigma-modification leakage
  weight_limit: 2.0        # projection |W_ij| <= limit [m/s^2]; null = none
  freeze_when_saturated: true  # no adaptation on an axis whose last applied u was saturated (anti-windup)
