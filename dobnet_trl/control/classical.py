"""Classical baselines as TorchRL policies: RISE and DOBC (NDOB + feedback, optional Sun & Guo RBF term).

`dobnet_trl.control.controllers` builds every non-learned method's policy from its config; this module holds the
controllers that the trajectory optimiser (its warm start) and the predictive MPC (its observer) build on.

Equations: the docstrings below (RISE; the corrected discrete NDOB and DOBC), paper section IV.A; docs/design/physics.md.

Each controller is a `TensorDictModuleBase` acting on the whole batch in one call. It reads "observation"
(x = [q - q_target, qdot]), "prev_action" (the applied, clipped u_{t-1}), "is_init" (InitTracker) and its own
state keys, and writes "action" (saturated to +-u_max) plus its new state under ("next", key), the convention
of `torchrl.modules.GRUModule`: `step_mdp` then moves the state to the root for the next step, and
`make_tensordict_primer()` registers the keys with the env so that the state survives the rollout/collector
path. Rows with is_init set ignore the incoming state and initialise it from the current observation, so
partial resets in a batched env reset exactly the rows that start a new episode.

The controllers are step-wise (not recurrent-mode modules): they are never trained, so a [B, T] batch is not
a use case.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import TensorDictPrimer

from dobnet_trl.envs.physics import VehicleParams

__all__ = ["ClassicalController", "RISEController", "DOBCController", "classical_from_method_cfg"]

OBSERVER_FORMS = ("corrected", "paper")


def _vec3(value: Any, name: str) -> torch.Tensor:
    """A gain given as a number or a list of three numbers (one per axis) -> float32 tensor [3]."""
    t = torch.as_tensor(OmegaConf.to_object(value) if OmegaConf.is_config(value) else value, dtype=torch.float32)
    if t.numel() == 1:
        t = t.reshape(1).expand(3).clone()
    if t.shape != (3,):
        raise ValueError(f"method.{name} must be a number or a list of 3 numbers, got {value!r}")
    return t


class ClassicalController(TensorDictModuleBase):
    """Common plumbing: key handling, saturation, primers. Subclasses implement `control`."""

    #: state key -> trailing shape of one environment's entry
    state_shapes: dict[str, tuple[int, ...]] = {}
    #: extra (non-state) outputs, e.g. "dhat"
    extra_out_keys: tuple[str, ...] = ()

    def __init__(self, params: VehicleParams, dt: float):
        super().__init__()
        self.dt = float(dt)
        p = params.to(dtype=torch.float32)
        # Buffers so that .to(device) moves the model with the policy.
        self.register_buffer("u_max", p.u_max.clone())
        self.register_buffer("inertia", p.inertia.clone())
        self.register_buffer("linear_drag", p.linear_drag.clone())
        self.register_buffer("quadratic_drag", p.quadratic_drag.clone())
        self.register_buffer("restoring", p.restoring.clone())
        self.state_keys = list(self.state_shapes)
        self.in_keys = ["observation", "prev_action", "is_init", *self.state_keys]
        self.out_keys = ["action", *self.extra_out_keys, *[("next", k) for k in self.state_keys]]

    # -------------------------------------------------------------------------------------- torchrl glue
    def make_tensordict_primer(self) -> TensorDictPrimer:
        """Primer for `env.append_transform(...)` (found by `get_primers_from_module`)."""
        specs = {k: Unbounded(shape=shape, dtype=torch.float32) for k, shape in self.state_shapes.items()}
        return TensorDictPrimer(Composite(specs), expand_specs=True)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation").to(self.u_max.dtype)
        prev_action = tensordict.get("prev_action").to(obs.dtype)
        is_init = tensordict.get("is_init", None)
        if is_init is None:
            raise KeyError("classical controllers need 'is_init' (put InitTracker in the env transforms)")
        batch = obs.shape[:-1]
        state = {}
        for key, shape in self.state_shapes.items():
            value = tensordict.get(key, None)
            # No primer (or a first call on a bare reset tensordict): every row must then be an episode start.
            state[key] = torch.zeros(*batch, *shape, dtype=obs.dtype, device=obs.device) if value is None else value
        action, new_state, extras = self.control(obs, prev_action, is_init.reshape(*batch, 1).bool(), state)
        action = torch.maximum(torch.minimum(action, self.u_max), -self.u_max)
        tensordict.set("action", action)
        for key, value in extras.items():
            tensordict.set(key, value)
        for key in self.state_keys:
            tensordict.set(("next", key), new_state[key])
        return tensordict

    def control(
        self, obs: torch.Tensor, prev_action: torch.Tensor, is_init: torch.Tensor, state: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        raise NotImplementedError

    # -------------------------------------------------------------------------------------- helpers
    def clip(self, u: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(u, self.u_max), -self.u_max)


class RISEController(ClassicalController):
    """Robust integral of the sign of the error (Fischer et al. 2014), discretised at dt (reference section 3).

        e2_t = -qdot_t + alpha1 (q_d - q_t)
        g_t  = (ks+1) alpha2 e2_t + beta sgn(e2_t)
        J_t  = clip(J_{t-1} + dt/2 (g_t + g_{t-1}), +-J_max),   J_0 = clip(-(ks+1) e2_0, +-J_max)
        u_t  = clip((ks+1) e2_t + J_t, +-u_max)

    J is the WHOLE integral-type term (integral minus the (ks+1) e2(0) offset), so the anti-windup clip never
    leaves an uncancellable offset: clipping the integral alone while keeping -(ks+1) e2(0) leaves a permanent
    bias when the initial error is large. The reference's I_t <- J_t + (ks+1) e2_0 bookkeeping is the same
    recursion written in J, so e2(0) only enters through J_0 and needs no state of its own.
    State: "rise_integral" (J) and "rise_e2_prev" (e2_{t-1}, for the trapezoid).
    """

    state_shapes = {"rise_integral": (3,), "rise_e2_prev": (3,)}

    def __init__(self, params: VehicleParams, dt: float, ks: Any = 800.0, alpha1: Any = 1.0, alpha2: Any = 4.0,
                 beta: Any = 80.0, e2_init_offset: bool = True, integral_limit: Any = None):
        super().__init__(params, dt)
        self.register_buffer("ks1", _vec3(ks, "ks") + 1.0)
        self.register_buffer("alpha1", _vec3(alpha1, "alpha1"))
        self.register_buffer("alpha2", _vec3(alpha2, "alpha2"))
        self.register_buffer("beta", _vec3(beta, "beta"))
        limit = self.u_max.clone() if integral_limit is None else _vec3(integral_limit, "integral_limit")
        self.register_buffer("integral_limit", limit)
        self.e2_init_offset = bool(e2_init_offset)

    def _g(self, e2: torch.Tensor) -> torch.Tensor:
        return self.ks1 * self.alpha2 * e2 + self.beta * torch.sign(e2)

    def control(self, obs, prev_action, is_init, state):
        q, qdot = obs[..., :3], obs[..., 3:]
        e2 = -qdot - self.alpha1 * q  # e1 = q_d - q = -(q - q_target)
        lim = self.integral_limit
        j_init = -self.ks1 * e2 if self.e2_init_offset else torch.zeros_like(e2)
        j_step = state["rise_integral"] + 0.5 * self.dt * (self._g(e2) + self._g(state["rise_e2_prev"]))
        j = torch.where(is_init, j_init, j_step)
        j = torch.maximum(torch.minimum(j, lim), -lim)  # anti-windup on the whole integral-type term
        u = self.clip(self.ks1 * e2 + j)
        return u, {"rise_integral": j, "rise_e2_prev": e2}, {}


class DOBCController(ClassicalController):
    """Nonlinear disturbance observer (Chen 2000) on the nominal model + PD feedback with compensation.

    Observer (p = c M_n qdot, L = c I), "corrected" form (default, reference section 4):
        ytilde_t = (G_n(x_t) + G_n(x_{t-1}))/2 - p(x_{t-1}) - u_{t-1},  y_t = (1 - c dt) y_{t-1} + c dt ytilde_t
        dhat_t = y_t + p(x_t),   y_0 = -p(x_0) (so dhat_0 = 0)
    i.e. an exact first-order low-pass (pole 1 - c dt) of the one-step inverse dynamics.
    "paper" form (the printed equation, with its index mismatch):
        dhat = y_{t-1} + p(x_t) is used at t, then ytilde_t = G_n(x_t) - p(x_t) - u_{t-1}, y_t as above.
    Control: u_t = clip(M_n (-Kp q - Kd qdot) + G_n(x_t) - dhat_t), Kp = wn^2, Kd = 2 zeta wn.

    Sun & Guo RBF option (rbf.enabled): per-axis RBF network Dhat_i = W_i^T h(qdot_i) for the model residual in
    acceleration units; the observer runs on G_aug = G_n - M_n Dhat, the control adds -M_n Dhat and the weights
    follow W <- W + dt Gamma (h s - sigma_w W), s = qdot + lambda q. With zeta = 1 and lambda = wn, the PD law
    equals -lambda qdot - K s (K = wn), the feedback the weight law was derived for. Sun & Guo ignore input
    limits; under |d| > u_max s never vanishes and the law integrates it without bound, so two anti-windup
    options (freeze_when_saturated, weight_limit projection) keep it bounded. Note that dhat then estimates d
    minus the network's residual error (M_n (Dhat - Delta)), not d alone.
    State: "dob_y" [3], "dob_x_prev" [6] (+ "rbf_weights" [3, J] when enabled). Writes "dhat" [3].
    """

    extra_out_keys = ("dhat",)

    def __init__(self, params: VehicleParams, dt: float, c: Any = 10.0, wn: Any = 3.0, zeta: Any = 1.0,
                 observer_form: str = "corrected", mass_scale: Any = 1.0, drag_scale: Any = 1.0,
                 rbf: Mapping[str, Any] | None = None):
        rbf = dict(rbf or {})
        self.rbf_enabled = bool(rbf.get("enabled", False))
        num_centres = int(rbf.get("num_centres", 9))
        # Per-instance state layout (the class attribute is the default without the RBF weights).
        self.state_shapes = {"dob_y": (3,), "dob_x_prev": (6,)}
        if self.rbf_enabled:
            self.state_shapes["rbf_weights"] = (3, num_centres)
        super().__init__(params, dt)
        if observer_form not in OBSERVER_FORMS:
            raise ValueError(f"method.observer_form must be one of {OBSERVER_FORMS}, got {observer_form!r}")
        self.observer_form = observer_form
        self.register_buffer("c", _vec3(c, "c"))
        if ((self.c * self.dt <= 0) | (self.c * self.dt >= 2)).any():
            raise ValueError(f"method.c must satisfy 0 < c dt < 2 for a stable observer, got c={c}, dt={dt}")
        wn_t, zeta_t = _vec3(wn, "wn"), _vec3(zeta, "zeta")
        self.register_buffer("kp", wn_t**2)
        self.register_buffer("kd", 2.0 * zeta_t * wn_t)
        # Nominal model: what the controller believes (mismatch options for the Sun & Guo comparison).
        self.register_buffer("m_n", self.inertia * _vec3(mass_scale, "nominal.mass_scale"))
        drag = _vec3(drag_scale, "nominal.drag_scale")
        self.register_buffer("dl_n", self.linear_drag * drag)
        self.register_buffer("dq_n", self.quadratic_drag * drag)
        if self.rbf_enabled:
            span = float(rbf.get("centre_range", 1.5))
            self.register_buffer("rbf_centres", torch.linspace(-span, span, num_centres))
            self.rbf_width = float(rbf.get("width", 0.375))
            lam = rbf.get("lambda", None)
            self.register_buffer("rbf_lambda", wn_t.clone() if lam is None else _vec3(lam, "rbf.lambda"))
            self.rbf_gamma = float(rbf.get("gamma", 2.0))
            self.rbf_sigma = float(rbf.get("sigma_w", 1.0e-3))
            limit = rbf.get("weight_limit", None)
            self.rbf_weight_limit = None if limit is None else float(limit)
            self.rbf_freeze_when_saturated = bool(rbf.get("freeze_when_saturated", False))

    def nominal_g(self, qdot: torch.Tensor) -> torch.Tensor:
        return self.dl_n * qdot + self.dq_n * qdot.abs() * qdot + self.restoring

    def _rbf_features(self, qdot: torch.Tensor) -> torch.Tensor:
        return torch.exp(-((qdot.unsqueeze(-1) - self.rbf_centres) ** 2) / (2.0 * self.rbf_width**2))

    def control(self, obs, prev_action, is_init, state):
        q, qdot = obs[..., :3], obs[..., 3:]
        x_prev = torch.where(is_init, obs, state["dob_x_prev"])
        qdot_prev = x_prev[..., 3:]
        cdt = self.c * self.dt
        if self.rbf_enabled:
            weights = torch.where(is_init.unsqueeze(-1), 0.0, state["rbf_weights"])

            def g_model(v: torch.Tensor) -> torch.Tensor:  # G_aug = G_n - M_n Dhat(qdot): NN-augmented model
                return self.nominal_g(v) - self.m_n * (weights * self._rbf_features(v)).sum(-1)
        else:
            g_model = self.nominal_g
        p_now = self.c * self.m_n * qdot
        y_init = -p_now  # dhat_0 = 0
        y_prev = torch.where(is_init, y_init, state["dob_y"])
        if self.observer_form == "corrected":
            ytilde = 0.5 * (g_model(qdot) + g_model(qdot_prev)) - self.c * self.m_n * qdot_prev - prev_action
            y = torch.where(is_init, y_init, (1.0 - cdt) * y_prev + cdt * ytilde)
            dhat = y + p_now
        else:  # the printed form: dhat_{t-1} = y_{t-1} + p(x_t), p at x_t inside ytilde
            dhat = y_prev + p_now
            ytilde = g_model(qdot) - p_now - prev_action
            y = torch.where(is_init, y_init, (1.0 - cdt) * y_prev + cdt * ytilde)
        new_state = {"dob_y": y, "dob_x_prev": obs}
        accel = -self.kp * q - self.kd * qdot
        u = self.m_n * accel + self.nominal_g(qdot) - dhat
        if self.rbf_enabled:
            h = self._rbf_features(qdot)
            s = qdot + self.rbf_lambda * q
            step = self.dt * self.rbf_gamma * (h * s.unsqueeze(-1) - self.rbf_sigma * weights)
            if self.rbf_freeze_when_saturated:
                # Conditional adaptation: under saturation s cannot go to zero (|d| > u_max), and the weight law
                # integrates s like an unbounded integrator (it wound up to ~100 m/s^2 in 10 s on `large`).
                saturated = prev_action.abs() >= self.u_max * (1.0 - 1e-6)
                step = torch.where(saturated.unsqueeze(-1), 0.0, step)
            weights = weights + step
            if self.rbf_weight_limit is not None:  # projection onto |W_ij| <= limit (bounded Dhat)
                weights = weights.clamp(-self.rbf_weight_limit, self.rbf_weight_limit)
            u = u - self.m_n * (weights * h).sum(-1)
            new_state["rbf_weights"] = weights
        return self.clip(u), new_state, {"dhat": dhat}


def classical_from_method_cfg(method: Mapping[str, Any], params: VehicleParams, dt: float) -> ClassicalController:
    """RISE or DOBC from its method config (conf/method/<name>.yaml: every key read as the file has it)."""
    name = method["name"]
    if name == "rise":
        return RISEController(params, dt, ks=method["ks"], alpha1=method["alpha1"], alpha2=method["alpha2"],
                              beta=method["beta"], e2_init_offset=method["e2_init_offset"],
                              integral_limit=method["integral_limit"])
    if name == "dobc":
        nominal, rbf = method["nominal"], method["rbf"]
        if isinstance(rbf, DictConfig):
            rbf = OmegaConf.to_container(rbf, resolve=True)
        return DOBCController(params, dt, c=method["c"], wn=method["wn"], zeta=method["zeta"],
                              observer_form=method["observer_form"], mass_scale=nominal["mass_scale"],
                              drag_scale=nominal["drag_scale"], rbf=rbf)
    raise ValueError(f"no classical controller named {name!r} here (rise, dobc; dobnet_trl.control.controllers builds "
                     "the others)")

