"""A causal predictive controller: disturbance observer -> online predictor of d -> receding-horizon box-iLQR.

Between the feedback baselines (RISE, DOBC: only the present estimate) and the oracle (the whole future d), this
controller uses what a real vehicle has: the observation, its own previous action and its own state.

1. Observer: the corrected nonlinear DOB of the DOBC (`classical.DOBCController`, c = 10 /s), whose dhat is an
   exact first-order low-pass of the one-step inverse dynamics dtilde_t (the step-mean of d over [t, t+1]):
       dhat_{t+1} = (1 - c dt) dhat_t + c dt dtilde_t.
2. Predictor: per environment and axis, an autoregressive model fitted by batched least squares to the last
   `window` steps of dhat, with lags that are multiples of `lag` steps (0.2 s at lag 4):
       x_n = sum_{i=1..p} a_i x_{n - lag i}.
   A sum of m sinusoids (and its low-pass, which is again such a sum) satisfies this exactly with p = 2m at any
   lag, so the fit uses every full-rate row of the window (noise averaging) while the lag spacing keeps the
   regressors apart (conditioning). The "symmetric" form imposes the palindromic characteristic polynomial of
   undamped sinusoids (a_p = -1, a_i = a_{p-i}): p/2 unknowns instead of p, roots pinned to the unit circle.
   The predicted dhat is deconvolved back to dtilde with the known observer pole (undoing its 0.1 s lag).
3. MPC: every `replan_every` steps, the batched box-iLQR of `dobnet_trl.control.trajopt` on the vehicle model over
   `horizon` steps with the predicted d, warm-started from the shifted previous plan; the plan is applied open
   loop until the next re-plan.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch

from dobnet_trl.control.classical import ClassicalController, DOBCController
from dobnet_trl.control.trajopt import Problem, ilqr
from dobnet_trl.envs.physics import VehicleParams

__all__ = ["PREDICTOR_FORMS", "ar_fit", "ar_forecast", "deconvolve_observer", "predict_step_means",
           "PredictiveMPCController"]

PREDICTOR_FORMS = ("ar", "symmetric", "hold")


def _regressors(series: torch.Tensor, order: int, lag: int, form: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Rows n = order*lag .. L-1 of the regression: targets y [N, R] and regressors X [N, R, k]."""
    span = order * lag
    length = series.shape[-1]
    rows = torch.arange(span, length, device=series.device)
    lagged = series[:, rows.unsqueeze(-1) - lag * torch.arange(0, order + 1, device=series.device)]  # [N, R, p+1]
    if form == "ar":
        return lagged[..., 0], lagged[..., 1:]
    # symmetric: x_n + x_{n-p lag} = sum_{i<p/2} a_i (x_{n-i lag} + x_{n-(p-i) lag}) + a_{p/2} x_{n-p/2 lag}
    half = order // 2
    i = torch.arange(1, half, device=series.device)
    pairs = lagged[..., i] + lagged[..., order - i]
    x = torch.cat([pairs, lagged[..., half:half + 1]], -1)
    return lagged[..., 0] + lagged[..., order], x


def ar_fit(series: torch.Tensor, valid: torch.Tensor, order: int, lag: int = 1, ridge: float = 1e-6,
           form: str = "ar") -> tuple[torch.Tensor, torch.Tensor]:
    """Batched least-squares AR coefficients of series [N, L] (oldest first) on its last `valid` [N] samples.

    Returns the full coefficient vectors a [N, order] (x_n = sum_i a_i x_{n - lag i}) and ok [N]: enough rows
    (at least twice the unknowns) for a fit. The ridge is relative to the mean squared regressor column norm (the
    mean diagonal of X'X), so it is scale-free; ridge = 0 is the plain least-squares fit. Float64 inside."""
    if form not in ("ar", "symmetric"):
        raise ValueError(f"ar_fit form must be ar or symmetric, got {form!r}")
    if form == "symmetric" and order % 2:
        raise ValueError(f"the symmetric AR form needs an even order, got {order}")
    x = series.to(torch.float64)
    y, reg = _regressors(x, order, lag, form)  # [N, R], [N, R, k]
    length = x.shape[-1]
    rows = torch.arange(order * lag, length, device=x.device)
    # a row is usable when its oldest regressor lies inside the valid tail of the window
    mask = (rows - order * lag >= length - valid.to(rows.device).unsqueeze(-1)).to(x.dtype)  # [N, R]
    k = reg.shape[-1]
    ok = mask.sum(-1) >= 2 * k
    xm, ym = reg * mask.unsqueeze(-1), y * mask
    # Ridge as extra rows sqrt(lam) I, solved by QR: the normal equations square the condition number, which at
    # 0.05 s sampling of 3-10 s periods loses the noiseless fit entirely (tested). lam is relative to the mean
    # squared column norm (scale-free); rows without enough data get lam = 1 (a harmless dummy solve).
    scale = xm.pow(2).sum(-2).mean(-1).clamp_min(1e-12)  # [N]
    lam = torch.where(ok, ridge * scale, scale)
    eye = torch.eye(k, dtype=x.dtype, device=x.device)
    xa = torch.cat([xm, lam.sqrt().reshape(-1, 1, 1) * eye], -2)
    ya = torch.cat([ym, torch.zeros(ym.shape[0], k, dtype=x.dtype, device=x.device)], -1)
    coef = torch.linalg.lstsq(xa, ya.unsqueeze(-1)).solution.squeeze(-1)
    if form == "symmetric":
        half = order // 2
        full = torch.zeros(*coef.shape[:-1], order, dtype=x.dtype, device=x.device)
        full[..., :half - 1] = coef[..., :half - 1]
        full[..., half - 1] = coef[..., half - 1]
        full[..., half:order - 1] = coef[..., :half - 1].flip(-1)
        full[..., order - 1] = -1.0
        coef = full
    return coef, ok


def ar_forecast(series: torch.Tensor, coef: torch.Tensor, lag: int, steps: int) -> torch.Tensor:
    """Iterate x_n = sum_i a_i x_{n - lag i} forward `steps` samples past the end of series [N, L] -> [N, steps]."""
    order = coef.shape[-1]
    buf = series.to(coef.dtype)[:, -order * lag:]
    out = []
    offsets = lag * torch.arange(1, order + 1, device=buf.device)
    for _ in range(steps):  # time recursion; batched over every series
        nxt = (buf[:, buf.shape[-1] - offsets] * coef).sum(-1, keepdim=True)
        out.append(nxt)
        buf = torch.cat([buf[:, 1:], nxt], -1)
    return torch.cat(out, -1)


def deconvolve_observer(dhat: torch.Tensor, cdt: torch.Tensor | float) -> torch.Tensor:
    """dtilde_t = (dhat_{t+1} - (1 - c dt) dhat_t) / (c dt) along the last dim: [..., n+1] -> [..., n]."""
    return (dhat[..., 1:] - (1.0 - cdt) * dhat[..., :-1]) / cdt


def predict_step_means(history: torch.Tensor, valid: torch.Tensor, horizon: int, order: int, lag: int,
                       ridge: float, form: str, cdt: torch.Tensor | float | None, bound: torch.Tensor) -> torch.Tensor:
    """Predicted step-mean disturbance over the next `horizon` periods from a dhat history [N, L] (newest last).

    Rows without enough valid history hold their last value; the prediction is clipped to +-bound [N]. With
    `cdt` (the observer's c dt) the forecast dhat is deconvolved into the observer's input (undoing its lag).
    Returns [N, horizon+1]: entry 0 is the estimate for the period just finished (its stage-time interpolation
    needs it), entries 1..horizon the periods t .. t+horizon-1."""
    x = history.to(torch.float64)
    last = x[:, -1:]
    if form == "hold":
        return last.expand(-1, horizon + 1).clone()
    coef, ok = ar_fit(x, valid, order, lag, ridge, form)
    future = ar_forecast(x, coef, lag, horizon)  # dhat_{t+1} .. dhat_{t+H}
    if cdt is not None:
        seq = torch.cat([x[:, -2:], future], -1)  # dhat_{t-1} .. dhat_{t+H}
        cdt_t = torch.as_tensor(cdt, dtype=x.dtype, device=x.device)
        means = deconvolve_observer(seq, cdt_t.reshape(-1, 1) if cdt_t.numel() > 1 else cdt_t)
    else:
        means = torch.cat([last, future], -1)  # dhat itself: dhat_{t+j} (the closest to d_{t+j-1}) for period t+j-1
    means = torch.where(ok.unsqueeze(-1) & torch.isfinite(means).all(-1, keepdim=True), means, last)
    b = bound.to(x.dtype).unsqueeze(-1)
    return torch.maximum(torch.minimum(means, b), -b)


def _stage_windows(means: torch.Tensor, substeps: int) -> torch.Tensor:
    """d at the RK4 stage times [B, H, 2 substeps + 1, 3] from step means [B, H+1, 3] (entry 0 = the period
    before), by linear interpolation between period midpoints."""
    horizon = means.shape[1] - 1
    stride = 2 * substeps
    frac = torch.arange(stride + 1, dtype=means.dtype, device=means.device) / stride  # 0 .. 1 within a period
    # time of each stage sample in "period-midpoint index" units: period j (1-based in `means`) has its
    # midpoint at index j; the stage at fraction f of period j is at j - 0.5 + f
    pos = torch.arange(1, horizon + 1, dtype=means.dtype, device=means.device).unsqueeze(-1) - 0.5 + frac
    pos = pos.clamp(0, horizon)
    lo = pos.floor().long().clamp(max=horizon - 1) if horizon > 0 else pos.long()
    w = (pos - lo).unsqueeze(-1)
    return means[:, lo] * (1 - w) + means[:, (lo + 1).clamp(max=horizon)] * w


class PredictiveMPCController(ClassicalController):
    """DOB estimate -> AR prediction of d over the horizon -> receding-horizon box-iLQR (module docstring).

    State (all per environment): the observer's "dob_y" [3], "dob_x_prev" [6]; "pred_history" [window, 3] (dhat,
    newest last), "pred_steps" [1] (steps since the episode start), "mpc_plan" [horizon, 3] and "mpc_age" [1]
    (steps since the plan was solved). Writes "dhat" [3] and "disturbance_forecast" [3] (the predicted step-mean
    of d for the current period). Only rows whose plan is due are re-solved, so partial resets work."""

    extra_out_keys = ("dhat", "disturbance_forecast")

    def __init__(self, params: VehicleParams, dt: float, state_cost: Any, action_cost: Any, *, horizon: int = 40,
                 replan_every: int = 4, window: int = 120, order: int = 6, lag: int = 4, form: str = "ar",
                 ridge: float = 1e-6, warmup_steps: int = 10, deconvolve: bool = True, max_iter: int = 20,
                 ftol: float = 1e-10, terminal_weight: float = 1.0, prediction_bound: float = 3.0,
                 substeps: int = 1, observer: Mapping[str, Any] | None = None):
        if horizon < 1 or not 1 <= replan_every <= horizon:
            raise ValueError(f"predictive_mpc needs 1 <= replan_every <= horizon, got {replan_every}, {horizon}")
        if form not in PREDICTOR_FORMS:
            raise ValueError(f"method.predictor.form must be one of {PREDICTOR_FORMS}, got {form!r}")
        if form != "hold" and window < order * lag + 2 * order:
            raise ValueError(f"method.predictor.window={window} is too short for order {order} at lag {lag} "
                             f"(needs >= {order * lag + 2 * order} steps)")
        self.state_shapes = {"dob_y": (3,), "dob_x_prev": (6,), "pred_history": (window, 3), "pred_steps": (1,),
                             "mpc_plan": (horizon, 3), "mpc_age": (1,)}
        super().__init__(params, dt)
        obs_cfg = dict(observer or {})
        self.observer = DOBCController(params, dt, c=obs_cfg.get("c", 10.0), wn=3.0,
                                       observer_form=obs_cfg.get("observer_form", "corrected"))
        self.horizon, self.replan_every, self.window = int(horizon), int(replan_every), int(window)
        self.order, self.lag, self.form, self.ridge = int(order), int(lag), form, float(ridge)
        self.warmup_steps, self.deconvolve = int(warmup_steps), bool(deconvolve)
        self.max_iter, self.ftol, self.terminal_weight = int(max_iter), float(ftol), float(terminal_weight)
        self.prediction_bound, self.substeps = float(prediction_bound), int(substeps)
        self.register_buffer("state_cost", torch.as_tensor(state_cost, dtype=torch.float64).reshape(6))
        self.register_buffer("action_cost", torch.as_tensor(action_cost, dtype=torch.float64).reshape(3))
        self._params64 = params.to(dtype=torch.float64)

    def _apply(self, fn, recurse=True):  # keep the float64 planning model on the module's device
        out = super()._apply(fn, recurse)
        self._params64 = self._params64.to(device=self.u_max.device)
        return out

    def predict(self, history: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
        """Step means of d [B, H+1, 3] (entry 0: the last period) from the dhat history [B, W, 3]."""
        b = history.shape[0]
        valid = (steps.reshape(b) + 1 - self.warmup_steps).clamp(0, self.window).long()
        series = history.transpose(1, 2).reshape(b * 3, self.window)  # one series per (env, axis)
        cdt = (self.observer.c * self.dt).to(torch.float64).repeat(b) if self.deconvolve else None
        bound = (self.prediction_bound * self.u_max.to(torch.float64)).repeat(b)
        means = predict_step_means(series, valid.repeat_interleave(3), self.horizon, self.order, self.lag,
                                   self.ridge, self.form, cdt, bound)
        return means.reshape(b, 3, self.horizon + 1).transpose(1, 2)

    def solve(self, obs: torch.Tensor, means: torch.Tensor, guess: torch.Tensor) -> torch.Tensor:
        """Box-iLQR plans [B, H, 3] from states obs [B, 6] under predicted step means [B, H+1, 3]."""
        x = obs.to(torch.float64)
        problem = Problem(position=x[:, :3], velocity=x[:, 3:], windows=_stage_windows(means, self.substeps),
                          params=self._params64, dt=self.dt, substeps=self.substeps, state_cost=self.state_cost,
                          action_cost=self.action_cost, terminal_cost=self.state_cost * self.terminal_weight)
        return ilqr(problem, guess.to(torch.float64), self.max_iter, ftol=self.ftol).controls

    def control(self, obs, prev_action, is_init, state):
        _, obs_state, extras = self.observer.control(obs, prev_action, is_init,
                                                     {"dob_y": state["dob_y"], "dob_x_prev": state["dob_x_prev"]})
        dhat = extras["dhat"]
        init3 = is_init.unsqueeze(-1)
        history = torch.where(init3, dhat.unsqueeze(1).expand_as(state["pred_history"]),
                              torch.cat([state["pred_history"][:, 1:], dhat.unsqueeze(1)], 1))
        steps = torch.where(is_init, 0.0, state["pred_steps"] + 1.0)
        age = torch.where(is_init, float(self.horizon), state["mpc_age"])  # a new episode always re-plans
        plan = state["mpc_plan"]
        due = (age.reshape(-1) >= self.replan_every)
        forecast = torch.zeros_like(dhat)
        if bool(due.any()):
            rows = due.nonzero().squeeze(-1)
            means = self.predict(history[rows], steps[rows])  # [R, H+1, 3] float64
            u_max = self.u_max.to(torch.float64)
            # warm start: the unused tail of the previous plan, then cancel the predicted d on the new steps
            shift = age[rows].reshape(-1).long().clamp(max=self.horizon)
            idx = torch.arange(self.horizon, device=obs.device).unsqueeze(0) + shift.unsqueeze(-1)
            old = torch.gather(plan[rows].to(torch.float64), 1,
                               idx.clamp(max=self.horizon - 1).unsqueeze(-1).expand(-1, -1, 3))
            cancel = torch.maximum(torch.minimum(-means[:, 1:], u_max), -u_max)
            guess = torch.where((idx < self.horizon).unsqueeze(-1), old, cancel)
            new_plan = self.solve(obs[rows], means, guess).to(plan.dtype)
            plan = plan.index_copy(0, rows, new_plan)
            age = age.index_copy(0, rows, torch.zeros_like(age[rows]))
            forecast = forecast.index_copy(0, rows, means[:, 1].to(dhat.dtype))
        step_idx = age.reshape(-1).long().clamp(max=self.horizon - 1)
        u = plan[torch.arange(plan.shape[0], device=obs.device), step_idx]
        new_state = {**obs_state, "pred_history": history, "pred_steps": steps, "mpc_plan": plan,
                     "mpc_age": age + 1.0}
        return self.clip(u), new_state, {"dhat": dhat, "disturbance_forecast": forecast}


def predictive_from_method_cfg(method: Mapping[str, Any], params: VehicleParams, dt: float,
                               env_cfg: Mapping[str, Any]) -> PredictiveMPCController:
    """Build the controller from conf/method/predictive_mpc.yaml (every key read as the file has it, no second
    set of defaults here) and the env config (Q, R, substeps)."""
    pred, mpc = method["predictor"], method["mpc"]
    return PredictiveMPCController(
        params, dt, list(env_cfg["state_cost"]), list(env_cfg["action_cost"]),
        horizon=int(method["horizon"]), replan_every=int(method["replan_every"]),
        window=int(pred["window"]), order=int(pred["order"]), lag=int(pred["lag"]), form=str(pred["form"]),
        ridge=float(pred["ridge"]), warmup_steps=int(pred["warmup_steps"]), deconvolve=bool(pred["deconvolve"]),
        max_iter=int(mpc["max_iter"]), ftol=float(mpc["ftol"]), terminal_weight=float(mpc["terminal_weight"]),
        prediction_bound=float(pred["bound"]), substeps=int(env_cfg["substeps"]),
        observer={"c": method["c"], "observer_form": method["observer_form"]},
    )
