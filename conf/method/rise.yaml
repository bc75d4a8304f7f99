# RISE, robust integral of the sign of the error (Fischer et al. 2014), discretised at dt (trapezoid).
# Equations: dobnet_trl/control/classical.py (docs/design/physics.md); gain search: docs/experiments/baselines-notes.md. Gains: number or [x, y, z].
name: rise
kind: classical
ks: 800.0              # (ks+1) e2 proportional gain [N s/m]; keep ks+1 <~ 1000 at dt = 0.05
alpha1: 1.0            # e2 = edot + alpha1 e [1/s]
alpha2: 4.0            # integral of (ks+1) alpha2 e2 [1/s]
beta: 80.0             # sign gain [N/s] (a tuning gain: the RISE sufficient condition cannot hold when |d| > u_max)
e2_init_offset: true   # subtract (ks+1) e2(0) (u(0) = 0); false gives the same results after the transient
integral_limit: null   # anti-windup clip of the WHOLE integral-type term [N]; null = u_max
