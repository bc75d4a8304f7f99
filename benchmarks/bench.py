"""Benchmarks: `python -m benchmarks.bench SUBCOMMAND [options]` (from the repository root).

Not part of the installed package: the yardsticks below (`PlainAUV`, `PlainA2C`) re-implement the environment
and the A2C update in plain PyTorch only to measure what TorchRL's machinery costs; benchmarks/test_bench.py
checks that they compute what the project computes.

Subcommands are registered in `SUBCOMMANDS` (name -> function adding its argparse sub-parser, which sets
`func`): add one by writing `add_NAME_parser(subparsers)` and listing it there.

`env`: vehicle-steps per second (num_envs x steps / s) of
  (a) the composed TorchRL environment (`make_env_from_config`: AUVEnv + InitTracker, PreviousAction, StepCounter,
      RewardSum, CatFrames), stepped the way a collector does (`env.step_and_maybe_reset` with a fixed random-action
      policy, automatic partial resets at the end of each episode);
  (b) the base AUVEnv stepped the same way;
  (c) `PlainAUV`, a plain-PyTorch loop of the same dynamics (the same RK4, disturbance-table lookup, reward,
      truncation and per-row resets with the same disturbance sampler and random-number order: it reproduces
      the environment's rewards exactly), with no TorchRL or tensordict;
  (d) "plain+hist": the plain loop also doing the transforms' work (previous action, 10-step windows, step
      count, episode return) in plain PyTorch, the like-for-like counterpart of (a) (`--no-plain-history` skips it).
All are measured in the same run, interleaved, best of `--repeats`; the ratio columns say how many times faster
the plain loop is (1.00x = no TorchRL overhead). `--clock process` times this process's CPU time instead of the
elapsed time: steadier when other jobs share the machine.

    python -m benchmarks.bench env                          # num_envs 1 16 256 4096, 400 steps, best of 3
    python -m benchmarks.bench env --num-envs 256 --steps 1000 --repeats 5 --clock process env.substeps=2

`train`: frames/s of one A2C update (collect + GAE + loss + optimizer step), the project's (dobnet_trl.training's
  builders and its loop body `training.update.rl_update`) against `PlainA2C`, the same arithmetic in plain PyTorch (benchmarks/test_bench.py:
  same returns, advantages, losses, gradients, and the same weights after whole updates), and the ratio; then the
  `latency` table for DOB-Net (skip it with --no-latency).
`clone`: the DAgger warm start's two costs per method (one round's rollout with the teacher, one cloning step), the
  measured speeds behind scripts/reproduce.py's estimate of the default recipe.
`latency`: one control step of a learned controller at batch 1 (default DOB-Net n64): the TorchRL policy, the plain
  module of dobnet_trl.models.export, torch.compile, the torch.export program, AOTInductor and ONNX Runtime.

    python -m benchmarks.bench train [--quick] [--methods ...] [--num-envs ...] [--device cuda]
    python -m benchmarks.bench latency [--method dobnet_n64] [--no-compile] [--no-aoti]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any, Callable, Sequence

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type

from dobnet_trl.checkpoints import make_method_env, make_models
from dobnet_trl.config import compose
from dobnet_trl.envs import AUVEnv, make_env_from_config
from dobnet_trl.models.export import controller_from_actor, export_onnx, export_program, onnx_session
from dobnet_trl.models.networks import hidden_keys, needs_history
from dobnet_trl.models.plain_actor import PlainActor

from benchmarks.learners import PopulationBench, ProjectA2C  # noqa: F401  (bench.ProjectA2C: its old home)
from benchmarks.timing import CLOCKS, interleaved_rounds

# ------------------------------------------------------------------------------------------------ plain loop


class PlainAUV:
    """The environment's arithmetic as a plain PyTorch loop (no TorchRL, no tensordict).

    Built from an AUVEnv's configuration (same Integrator, Disturbance, costs and generator seed), it consumes
    random numbers in the same order, so `step(action)` returns exactly the rewards AUVEnv gives for the same
    actions (tests/test_env.py checks this): the benchmark compares like with like.
    """

    def __init__(self, env: Any, seed: int = 0, history: int = 0):
        self.n, self.device, self.dtype = env.num_envs, env.device, env.sim_dtype
        self.integrate = env._integrate
        self.disturbance = env.disturbance
        self.u_min, self.u_max = env._u_min, env._u_max
        self.q_col, self.r_col = env._q_col, env._r_col
        self.max_steps, self.stride = env.max_steps, env._stride
        self.first_cursor, self.last_cursor, self.cursor_step = env._first_cursor, env._last_cursor, env._cursor_step
        self.pos_range, self.vel_range = env.init_position_range, env.init_velocity_range
        self.history = int(history)
        self.rng = torch.Generator(device=self.device).manual_seed(int(seed))
        self.reset()

    def _draw(self, k: int):
        dev, dt = self.device, self.dtype
        pos = (2 * torch.rand(k, 3, generator=self.rng, device=dev, dtype=dt) - 1) * self.pos_range
        vel = (2 * torch.rand(k, 3, generator=self.rng, device=dev, dtype=dt) - 1) * self.vel_range
        return pos, vel, self.disturbance.sample(k, self.rng, dev, dt)

    def reset(self) -> torch.Tensor:
        n = self.n
        self.position, self.velocity, table = self._draw(n)
        self.table = table.transpose(0, 1).contiguous()  # time-major [S, N, 3], as AUVEnv stores it
        self.step_count = torch.zeros(n, dtype=torch.long, device=self.device)
        self.cursor = self.first_cursor.clone()
        self.state = torch.cat([self.position, self.velocity], -1)
        self.state_cost = (self.state * self.state) @ self.q_col
        if self.history:
            obs = self.state.float()
            self.prev_action = torch.zeros(n, 3, device=self.device)
            self.obs_hist = obs.repeat(1, self.history)
            self.act_hist = torch.zeros(n, 3 * self.history, device=self.device)
            self.episode_return = torch.zeros(n, 1, device=self.device)
        return self.state

    def _reset_rows(self, done: torch.Tensor) -> None:
        rows = done.squeeze(-1).nonzero().squeeze(-1)
        pos, vel, table = self._draw(rows.numel())
        self.position = self.position.index_copy(0, rows, pos)
        self.velocity = self.velocity.index_copy(0, rows, vel)
        self.table.index_copy_(1, rows, table.transpose(0, 1))
        self.step_count = self.step_count.index_fill(0, rows, 0)
        self.cursor = self.cursor.index_copy(1, rows, self.first_cursor.index_select(1, rows))
        self.state = torch.cat([self.position, self.velocity], -1)
        self.state_cost = (self.state * self.state) @ self.q_col
        if self.history:
            obs = self.state.float()
            self.prev_action = torch.where(done, 0.0, self.prev_action)
            self.obs_hist = torch.where(done, obs.repeat(1, self.history), self.obs_hist)
            self.act_hist = torch.where(done, 0.0, self.act_hist)
            self.episode_return = torch.where(done, 0.0, self.episode_return)

    def step(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Advance every vehicle; returns (observation before any reset, reward, done) and resets done rows."""
        if not math.isfinite(action.abs().amax()):
            raise ValueError("NaN or infinite action")
        force = torch.clamp(action.to(self.dtype), self.u_min, self.u_max)
        window = self.table.view(-1, 3).index_select(0, self.cursor.view(-1)).view(self.stride + 1, self.n, 3)
        self.position, self.velocity = self.integrate.stage_major(self.position, self.velocity, force, window)
        self.step_count = self.step_count + 1
        self.cursor = torch.minimum(self.cursor + self.cursor_step, self.last_cursor)
        state = torch.cat([self.position, self.velocity], -1)
        state_cost = (state * state) @ self.q_col
        done = (self.step_count >= self.max_steps).unsqueeze(-1)
        cost = self.state_cost + (force * force) @ self.r_col
        reward = -torch.where(done, cost + state_cost, cost)
        self.state, self.state_cost = state, state_cost
        if self.history:
            obs, f = state.float(), force.float()
            self.obs_hist = torch.cat([self.obs_hist[:, 6:], obs], -1)
            self.act_hist = torch.cat([self.act_hist[:, 3:], f], -1)
            self.prev_action = f
            self.episode_return = self.episode_return + reward
        if bool(done.any()):
            self._reset_rows(done)
        return state, reward, done


# ------------------------------------------------------------------------------------------------ timing




def _time_loop(step_fn: Callable[[int], None], steps: int, clock: Callable[[], float] = time.perf_counter) -> float:
    start = clock()
    for i in range(steps):
        step_fn(i)
    return clock() - start


def _env_variants(cfg: Any, num_envs: int, steps: int, warmup: int, seed: int, history: bool, plain_history: bool):
    """name -> (prepare() -> step_fn) for one num_envs; every variant sees the same action sequence."""
    gen = torch.Generator().manual_seed(seed + 1)
    u_max = float(max(cfg.env.u_max))  # env.u_max: per-axis limits
    device = torch.device(cfg.env.get("device", "cpu"))
    # A fixed random-action policy: +-1.25 u_max, so the environment's clipping is exercised.
    actions = ((2 * torch.rand(steps + warmup, num_envs, 3, generator=gen) - 1) * 1.25 * u_max).to(device)

    def torchrl(env):
        def prepare():
            state = {"td": env.reset()}

            def step_fn(i):
                td = state["td"]
                td.set("action", actions[i])
                _, state["td"] = env.step_and_maybe_reset(td)

            return step_fn

        return prepare

    def plain(with_history):
        def prepare():
            sim = PlainAUV(AUVEnv(cfg.env, cfg.disturbance, num_envs=num_envs, seed=seed),
                           seed=seed, history=int(cfg.env.history_length) if with_history else 0)
            return lambda i: sim.step(actions[i])

        return prepare

    variants = {
        "torchrl": torchrl(make_env_from_config(cfg, num_envs=num_envs, seed=seed, history=history)),
        "base": torchrl(AUVEnv(cfg.env, cfg.disturbance, num_envs=num_envs, seed=seed)),
        "plain": plain(False),
    }
    if plain_history:
        variants["plain_hist"] = plain(True)
    return variants


def bench_env(cfg: Any, num_envs_list, steps: int, repeats: int, warmup: int = 10, seed: int = 0,
              history: bool = True, plain_history: bool = True, clock: str = "wall",
              log: Callable[[str], None] = print) -> list[dict]:
    """Measure every variant at each num_envs; returns one row (dict) per num_envs, steps/s = vehicle-steps/s.

    clock "wall" (perf_counter) or "process" (this process's CPU time: steadier on a shared, loaded machine).
    """
    rows = []
    for n in num_envs_list:
        variants = _env_variants(cfg, n, steps, warmup, seed, history, plain_history)
        best = {name: float("inf") for name in variants}
        for _ in range(repeats):
            for name, prepare in variants.items():  # interleaved, so load changes hit every variant alike
                step_fn = prepare()
                for i in range(warmup):
                    step_fn(steps + i)
                best[name] = min(best[name], _time_loop(step_fn, steps, CLOCKS[clock]))
        row = {"num_envs": n, **{f"{k}_steps_per_s": n * steps / v for k, v in best.items()}}
        row["plain_over_torchrl"] = best["torchrl"] / best["plain"]
        row["plain_over_base"] = best["base"] / best["plain"]
        if plain_history:
            row["plain_hist_over_torchrl"] = best["torchrl"] / best["plain_hist"]
        rows.append(row)
        log(_format_row(row, plain_history))
    return rows


def _format_header(plain_history: bool) -> str:
    cols = ["num_envs", "TorchRL env", "base AUVEnv", "plain loop"] + (["plain+hist"] if plain_history else [])
    cols += ["plain/TorchRL", "plain/base"] + (["plain+hist/TorchRL"] if plain_history else [])
    return "| " + " | ".join(cols) + " |\n|" + "---|" * len(cols)


def _format_row(row: dict, plain_history: bool) -> str:
    k = lambda v: f"{v / 1e3:,.1f} k"  # noqa: E731
    cells = [str(row["num_envs"]), k(row["torchrl_steps_per_s"]), k(row["base_steps_per_s"]), k(row["plain_steps_per_s"])]
    if plain_history:
        cells.append(k(row["plain_hist_steps_per_s"]))
    cells += [f"{row['plain_over_torchrl']:.2f}x", f"{row['plain_over_base']:.2f}x"]
    if plain_history:
        cells.append(f"{row['plain_hist_over_torchrl']:.2f}x")
    return "| " + " | ".join(cells) + " |"


def _cmd_env(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    overrides = [f"disturbance={args.disturbance}", f"env.device={args.device}"] + list(args.overrides)
    cfg = compose(overrides)
    print(f"# env steps/s (vehicle-steps/s = num_envs x steps / s), disturbance={args.disturbance}, "
          f"device={args.device}, threads={args.threads}, {args.steps} steps x best of {args.repeats}, "
          f"{args.clock} clock, history={'on' if args.history else 'off'}; torch {torch.__version__}")
    print("# TorchRL env: make_env_from_config + step_and_maybe_reset (as a collector); plain: PlainAUV "
          "(same dynamics, no TorchRL); plain/X: how many times faster the plain loop is")
    print(_format_header(not args.no_plain_history))
    rows = bench_env(cfg, args.num_envs, args.steps, args.repeats, warmup=args.warmup, seed=args.seed,
                     history=args.history, plain_history=not args.no_plain_history, clock=args.clock)
    _write_json(args, rows)
    return 0


def _write_json(args: argparse.Namespace, rows: list) -> None:
    """--json FILE: the measured rows and the arguments that produced them."""
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"args": vars(args) | {"func": None}, "rows": rows}, handle, indent=2)


def add_env_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("env", help="environment steps/s: TorchRL env vs base env vs plain PyTorch loop",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[1, 16, 256, 4096])
    p.add_argument("--steps", type=int, default=400, help="timed steps per measurement (default 400 = 2 episodes)")
    p.add_argument("--repeats", type=int, default=3, help="measurements per variant; the best is reported")
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--disturbance", default="large")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1 is fastest on small machines)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                   help="wall: elapsed time; process: this process's CPU time (steadier when the machine is shared)")
    p.add_argument("--no-history", dest="history", action="store_false", help="compose the env without CatFrames")
    p.add_argument("--no-plain-history", action="store_true", help="skip the plain loop with the transforms' work")
    p.add_argument("--json", default=None, help="also write the rows to this JSON file")
    p.add_argument("overrides", nargs="*", help="hydra overrides, e.g. env.substeps=2")
    p.set_defaults(func=_cmd_env)



# ------------------------------------------------------------------------------------------------ train: yardstick
#
# The plain-PyTorch A2C update: PlainAUV + the project's networks evaluated as plain modules (plain_actor.PlainActor,
# PlainCritic: the same nn.Modules, no tensordict) + hand-written sampling / log-probability / entropy of the action
# distribution (PlainActor: Normal or TanhNormal), GAE with lambda (= 1: Algorithm 1's k-step returns), A2C loss,
# RMSprop and gradient clipping. benchmarks/test_bench.py checks
# that on a batch collected by the project's collector it gives the same returns, advantages, losses and
# gradients as the project's GAE + A2CLoss.


class PlainCritic(torch.nn.Module):
    """The critic's TensorDictSequential as plain PyTorch (the same sub-modules, shared weights)."""

    def __init__(self, critic: Any, value_key: str = "state_value"):
        super().__init__()
        modules = list(critic.module) if isinstance(critic, TensorDictSequential) else [critic]
        self.blocks = torch.nn.ModuleList()
        self.block_in: list[list[str]] = []
        self.block_out: list[list[str]] = []
        for m in modules:
            if not isinstance(m, TensorDictModule):
                raise NotImplementedError(f"cannot convert critic block {type(m).__name__}")
            self.blocks.append(m.module)
            self.block_in.append([str(k) for k in m.in_keys])
            self.block_out.append([str(k) for k in m.out_keys])
        self.in_keys = [str(k) for k in critic.in_keys]
        self.value_key = value_key

    def forward(self, values: dict[str, torch.Tensor]) -> torch.Tensor:
        env = dict(values)
        for block, in_keys, out_keys in zip(self.blocks, self.block_in, self.block_out):
            out = block(*[env[k] for k in in_keys])
            if len(out_keys) == 1:
                env[out_keys[0]] = out
            else:
                env.update(zip(out_keys, out))
        return env[self.value_key]


def plain_gae(value, next_value, reward, done, terminated, gamma: float, lmbda: float):
    """(advantage, value_target) [B, T, 1]: GAE with the done/terminated convention of TorchRL (bootstrap at
    truncations, zero at terminations, stop at every done); lambda = 1 gives the k-step returns."""
    delta = reward + gamma * next_value * (~terminated) - value
    keep = (gamma * lmbda) * (~done).to(value.dtype)
    advantage = torch.empty_like(delta)
    running = torch.zeros_like(delta[:, 0])
    for t in range(delta.shape[1] - 1, -1, -1):
        running = delta[:, t] + keep[:, t] * running
        advantage[:, t] = running
    return advantage, advantage + value


class LossConfig:
    """The loss hyper-parameters the project's make_loss reads from cfg.train."""

    def __init__(self, train_cfg: Any):
        self.gamma = float(train_cfg.gamma)
        self.lmbda = float(train_cfg.gae_lambda)
        self.entropy_coeff = float(train_cfg.entropy_coeff)
        self.critic_coeff = float(train_cfg.critic_coeff)
        self.loss_critic_type = str(train_cfg.loss_critic_type)
        self.samples_mc_entropy = int(train_cfg.get("samples_mc_entropy", 1))
        self.normalize_advantage = bool(train_cfg.get("normalize_advantage", False))
        self.reward_scale = float(train_cfg.get("reward_scale", 1.0))
        # TorchRL's GAE evaluates the next-step values with "is_init" = next is_init OR is_init, so the critic masks
        # the hidden state h_t it reads at the first step of every episode (status/speed.md); False: unmasked.
        self.next_is_init_or = False  # train.compute_advantages: V(next) sees the unmasked h_t


def _distance(target: torch.Tensor, value: torch.Tensor, kind: str) -> torch.Tensor:
    F = torch.nn.functional
    if kind == "l2":
        return F.mse_loss(target, value, reduction="none")
    if kind == "l1":
        return F.l1_loss(target, value, reduction="none")
    if kind == "smooth_l1":
        return F.smooth_l1_loss(target, value, reduction="none")
    raise ValueError(f"unknown loss_critic_type {kind!r}")


def plain_a2c_loss(actor: Any, critic: PlainCritic, batch: dict, hp: LossConfig, aligned: bool | None = None) -> dict:
    """The project's update arithmetic on a [B, T] batch (dict of tensors, "next" a dict of the next-step
    tensors): GAE (no grad) then A2C's objective, entropy bonus and critic loss, each averaged over the batch.

    As TorchRL's GAE does, the next-step values are computed with "is_init" = next is_init OR is_init (the
    critic then masks the hidden state it reads at the step after an episode start)."""
    nxt = batch["next"]
    with torch.no_grad():
        value = critic({k: batch[k] for k in critic.in_keys})
        next_in = {k: nxt[k] for k in critic.in_keys if k != "is_init"}
        if "is_init" in critic.in_keys:
            next_in["is_init"] = nxt["is_init"] | batch["is_init"] if hp.next_is_init_or else nxt["is_init"]
        next_value = critic(next_in)
        reward = nxt["reward"] * hp.reward_scale if hp.reward_scale != 1.0 else nxt["reward"]
        advantage, target = plain_gae(value, next_value, reward, nxt["done"], nxt["terminated"], hp.gamma, hp.lmbda)
        if hp.normalize_advantage:
            advantage = (advantage - advantage.mean()) / advantage.std().clamp_min(1e-8)
    loc, scale = actor.sequence({k: batch[k] for k in actor.input_keys}, [batch[k] for k in actor.hidden_keys],
                                batch["is_init"], aligned=aligned)
    log_prob = actor.log_prob(loc, scale, batch["action"])
    loss_objective = (-(log_prob.unsqueeze(-1) * advantage)).mean()
    entropy = actor.entropy(loc, scale, hp.samples_mc_entropy).unsqueeze(-1)  # analytic, or Monte-Carlo (TanhNormal)
    loss_entropy = (-hp.entropy_coeff * entropy).mean()
    value_grad = critic({k: batch[k] for k in critic.in_keys})
    loss_critic = (hp.critic_coeff * _distance(target, value_grad, hp.loss_critic_type)).mean()
    return {"loss": loss_objective + loss_critic + loss_entropy, "loss_objective": loss_objective,
            "loss_critic": loss_critic, "loss_entropy": loss_entropy, "entropy": entropy.detach().mean(),
            "advantage": advantage, "value_target": target, "state_value": value, "next_state_value": next_value}


def batch_from_tensordict(td: Any, actor: Any, critic: PlainCritic) -> dict:
    """The plain loss's batch dict from a collected [B, T] TensorDict (for the equal-maths check)."""
    keys = set(actor.input_keys) | set(actor.hidden_keys) | set(critic.in_keys) | {"is_init", "action"}
    batch = {k: td.get(k) for k in keys}
    nxt = td.get("next")
    batch["next"] = {k: nxt.get(k) for k in set(critic.in_keys) | {"reward", "done", "terminated", "is_init"}}
    return batch


def _clip(params_actor, params_critic, max_norm: float, mode: str) -> torch.Tensor:
    if mode == "joint":
        return torch.nn.utils.clip_grad_norm_(params_actor + params_critic, max_norm)
    a = torch.nn.utils.clip_grad_norm_(params_actor, max_norm)
    c = torch.nn.utils.clip_grad_norm_(params_critic, max_norm)
    return torch.linalg.vector_norm(torch.stack([a, c]))


class PlainA2C:
    """The yardstick training loop: PlainAUV rollouts of `frames_per_env` steps with the plain actor, then the
    plain loss, RMSprop (or Adam) and gradient clipping, exactly as configured in cfg.train. The networks are built
    by the project's builders (same shapes, same initial weights for the same seed) and used as plain modules."""

    def __init__(self, cfg: Any, num_envs: int, seed: int = 0):
        torch.manual_seed(seed)
        spec_env = make_method_env(cfg, num_envs=num_envs, seed=seed)  # only for the networks' specs
        actor, critic = make_models(cfg, spec_env)
        self.actor, self.critic = PlainActor(actor), PlainCritic(critic)
        device = spec_env.device
        self.actor.to(device)
        history = int(cfg.env.history_length) if needs_history(cfg.method) else 0
        self.sim = PlainAUV(AUVEnv(cfg.env, cfg.disturbance, num_envs=num_envs, device=device, seed=seed),
                            seed=seed, history=history)
        self.n, self.steps, self.device = num_envs, int(cfg.train.frames_per_env), device
        self.hp = LossConfig(cfg.train)
        t = cfg.train
        self.params_actor = list(actor.parameters())
        self.params_critic = list(critic.parameters())
        params = self.params_actor + self.params_critic
        if t.optimizer == "rmsprop":
            self.optimizer = torch.optim.RMSprop(params, lr=float(t.lr), alpha=float(t.rmsprop_alpha),
                                                 eps=float(t.rmsprop_eps))
        else:
            self.optimizer = torch.optim.Adam(params, lr=float(t.lr))
        self.max_norm, self.clip_mode = float(t.max_grad_norm), str(t.clip_grad)
        self.u_min, self.u_max = self.sim.u_min.float(), self.sim.u_max.float()
        self.prev_action = torch.zeros(num_envs, 3, device=device)
        self.is_init = torch.ones(num_envs, 1, dtype=torch.bool, device=device)
        self.hiddens = [torch.zeros(num_envs, layers, h, device=device) for layers, h in self.actor.hidden_shapes]
        self.episode_return = torch.zeros(num_envs, 1, device=device)
        self.last_reward = float("nan")
        self._modules = (actor, critic)  # keep the TorchRL wrappers (and so the weights) alive

    def _inputs(self) -> dict[str, torch.Tensor]:
        sim = self.sim
        values = {"observation": sim.state.float(), "prev_action": self.prev_action}
        if sim.history:
            values["observation_history"], values["prev_action_history"] = sim.obs_hist, sim.act_hist
        return values

    def collect(self) -> dict:
        actor, sim = self.actor, self.sim
        keys = list(dict.fromkeys(actor.input_keys + [k for k in self.critic.in_keys if k not in actor.hidden_keys
                                                      and k != "is_init"]))
        cols: dict[str, list] = {k: [] for k in keys + actor.hidden_keys + ["is_init", "action"]}
        ncols: dict[str, list] = {k: [] for k in keys + actor.hidden_keys + ["reward", "done"]}
        with torch.no_grad():
            values = self._inputs()
            for _ in range(self.steps):
                loc, scale, new_hiddens = actor(values, self.hiddens)  # stored hiddens are zero at episode starts
                action = actor.sample(loc, scale)  # the policy's action; the env clips it to the thrust limits
                for k in keys:
                    cols[k].append(values[k])
                for k, h in zip(actor.hidden_keys, self.hiddens):
                    cols[k].append(h)
                cols["is_init"].append(self.is_init)
                cols["action"].append(action)
                state, reward, done = sim.step(action)
                force = torch.clamp(action, self.u_min, self.u_max)
                next_values = {"observation": state.float(), "prev_action": force}
                if sim.history:  # the windows before PlainAUV's reset of the done rows (CatFrames' "next" ones)
                    next_values["observation_history"] = torch.cat([values["observation_history"][:, 6:],
                                                                    next_values["observation"]], -1)
                    next_values["prev_action_history"] = torch.cat([values["prev_action_history"][:, 3:], force], -1)
                for k in keys:
                    ncols[k].append(next_values[k])
                for k, h in zip(actor.hidden_keys, new_hiddens):
                    ncols[k].append(h)
                ncols["reward"].append(reward)
                ncols["done"].append(done)
                self.episode_return = self.episode_return + reward
                self.prev_action = torch.where(done, 0.0, force)
                self.hiddens = [torch.where(done.unsqueeze(-1), 0.0, h) for h in new_hiddens]
                self.is_init = done
                if bool(done.any()):  # as the training loop logs the finished episodes' return
                    self.last_reward = float(self.episode_return[done].mean())
                    self.episode_return = torch.where(done, 0.0, self.episode_return)
                values = self._inputs()
        batch = {k: torch.stack(v, 1) for k, v in cols.items()}
        nxt = {k: torch.stack(v, 1) for k, v in ncols.items()}
        nxt["terminated"] = torch.zeros_like(nxt["done"])  # AUVEnv without terminate_distance: truncation only
        nxt["is_init"] = torch.zeros_like(nxt["done"])
        batch["next"] = nxt
        return batch

    def update(self) -> dict:
        batch = self.collect()
        out = plain_a2c_loss(self.actor, self.critic, batch, self.hp)
        loss = out["loss"]
        if not torch.isfinite(loss):
            raise RuntimeError("non-finite loss")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = _clip(self.params_actor, self.params_critic, self.max_norm, self.clip_mode)
        if not torch.isfinite(norm):
            raise RuntimeError("non-finite gradient norm")
        self.optimizer.step()
        return out


TRAIN_METHODS = ("dobnet_n64", "ra2c_xu", "a2c")


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench_train(make_cfg: Callable[[str, int], Any], methods, num_envs_list, seconds: float = 2.0, warmup: int = 2,
                repeats: int = 2, min_updates: int = 1, max_updates: int = 50, seed: int = 0, clock: str = "wall",
                log: Callable[[str], None] = print, learners=(1,)) -> list[dict]:
    """Per (method, num_envs): frames/s of the project's update (collect + loss + step) for each K in `learners`
    (K = 1: ProjectA2C, one ordinary learner; K > 1: benchmarks.learners.PopulationBench, K learners of num_envs
    vehicles each in one process, frames/s counting all K) and of one PlainA2C learner, one row per K.

    Every variant runs `warmup` updates, then `repeats` interleaved rounds (all K and the plain loop side by side,
    so the ratios between them are measured under the same load), each of a number of updates chosen from the
    variant's last warm-up update so that its round lasts about seconds / repeats; the best round counts."""
    rows = []
    timer = CLOCKS[clock]
    ks = list(dict.fromkeys(int(k) for k in learners))
    for method in methods:
        for n in num_envs_list:
            cfg = make_cfg(method, n)
            variants = {k: ProjectA2C(cfg, n, seed) if k == 1 else PopulationBench(cfg, k, n, seed) for k in ks}
            variants["plain"] = PlainA2C(cfg, n, seed)
            device = torch.device(cfg.env.device)
            frames = {name: (1 if name == "plain" else name) * n * int(cfg.train.frames_per_env) for name in variants}
            best, per_round = interleaved_rounds(variants, seconds, repeats, warmup, timer, min_updates,
                                                 max_updates, sync=lambda: _sync(device))
            for k in ks:
                variants[k].close()
            fps = {name: frames[name] / best[name] for name in variants}
            for k in ks:
                row = {"method": method, "learners": k, "num_envs": n, "updates_per_round": per_round[k],
                       "torchrl_frames_per_s": fps[k], "plain_frames_per_s": fps["plain"],
                       "torchrl_over_plain": fps[k] / fps["plain"],
                       "vs_one_learner": fps[k] / fps[1] if 1 in fps else float("nan")}
                rows.append(row)
                f = lambda v: f"{v / 1e3:,.1f} k"  # noqa: E731
                log(f"| {method} | {k} | {n} | {f(row['torchrl_frames_per_s'])} | {f(row['plain_frames_per_s'])} "
                    f"| {row['torchrl_over_plain']:.2f}x | {row['vs_one_learner']:.2f}x | {per_round[k]} x {repeats} |")
    return rows


def _cmd_train(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    if args.quick:
        args.seconds, args.repeats, args.warmup = min(args.seconds, 0.6), 1, 1

    def make_cfg(method: str, n: int):
        # preset=a2c: the plain yardstick re-implements the A2C update (the default recipe is PPO since the study)
        return compose([f"+method={method}", "preset=a2c", f"env.num_envs={n}", f"env.device={args.device}",
                        f"disturbance={args.disturbance}", "logger=none", "train.progress_bar=false",
                        f"threads={args.threads}"] + list(args.overrides))

    print(f"# training frames/s (collect {compose([]).train.frames_per_env} steps + GAE + A2C loss + optimizer step), "
          f"disturbance={args.disturbance}, device={args.device}, threads={args.threads}, ~{args.seconds:g} s per "
          f"variant and cell, best of {args.repeats} rounds, {args.clock} clock; torch {torch.__version__}")
    print("# TorchRL: train.py's builders (make_env/make_models/make_loss/make_optimizer/make_collector) and loop "
          "body; plain: PlainAUV + the same networks as plain modules + hand-written GAE/A2C (bench.PlainA2C)")
    print("# K: learners in one process (train.learners); TorchRL = all K learners' frames/s, plain = one plain "
          "learner; vs K=1: over the K = 1 row of the same cell")
    print("| method | K | num_envs | TorchRL | plain | TorchRL/plain | vs K=1 | updates x rounds |\n"
          "|---|---|---|---|---|---|---|---|")
    rows = bench_train(make_cfg, args.methods, args.num_envs, seconds=args.seconds, warmup=args.warmup,
                       repeats=args.repeats, seed=args.seed, clock=args.clock, learners=args.learners)
    if not args.no_latency:  # the one run: training throughput, then the control-step latency
        print("\n# (`python -m benchmarks.bench latency` for the latency's options)")
        latency = latency_table("dobnet_n64", calls=500 if args.quick else 2000, warmup=100, clock="thread",
                                threads=args.threads)
        rows = rows + [{"latency": row} for row in latency]
    _write_json(args, rows)
    return 0


def add_train_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("train", help="training frames/s: the project's update vs a plain-PyTorch loop",
                              description=_TRAIN_DOC, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", nargs="+", default=list(TRAIN_METHODS))
    p.add_argument("--num-envs", type=int, nargs="+", default=[16, 256, 1024])
    p.add_argument("--learners", type=int, nargs="+", default=[1],
                   help="K learners of num_envs each in one process (train.learners; dobnet_trl/training/population.py)")
    p.add_argument("--seconds", type=float, default=2.0, help="timed seconds per variant and cell (about)")
    p.add_argument("--repeats", type=int, default=2, help="interleaved rounds; the best counts")
    p.add_argument("--warmup", type=int, default=2, help="untimed updates first")
    p.add_argument("--quick", action="store_true", help="one short round per cell (~0.6 s)")
    p.add_argument("--disturbance", default="large")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--clock", choices=sorted(CLOCKS), default="wall")
    p.add_argument("--json", default=None, help="also write the rows to this JSON file")
    p.add_argument("--no-latency", action="store_true",
                   help="skip the DOB-Net control-step latency printed after the training table (~30 s)")
    p.add_argument("overrides", nargs="*", help="hydra overrides, e.g. train.frames_per_env=20")
    p.set_defaults(func=_cmd_train)


_TRAIN_DOC = """`train`: frames/s of one A2C update (collect frames_per_env steps of num_envs vehicles + GAE + loss +
optimizer step) of (a) the project's loop (train.py's builders and loop body: Collector, GAE, A2CLoss, RMSprop,
clip) and (b) bench.PlainA2C, the same arithmetic in plain PyTorch (PlainAUV, the same networks as plain modules,
hand-written action sampling, log-probability and entropy, GAE, A2C loss; benchmarks/test_bench.py checks it gives the same
returns, advantages, losses and gradients as (a) on the same batch). TorchRL/plain = (a)/(b) frames/s.
With --learners K ...: (a) also as K learners of num_envs vehicles each in one process (train.learners=K,
benchmarks.learners.PopulationBench), its frames/s counting all K; every K and (b) run interleaved in each cell.

    python -m benchmarks.bench train                       # dobnet_n64 ra2c_xu a2c x 16 256 1024, ~2 s per cell,
                                                           # then the DOB-Net control-step latency (--no-latency)
    python -m benchmarks.bench train --quick --num-envs 16 256
    python -m benchmarks.bench train --methods dobnet_n64 --num-envs 16 --learners 1 8 16 --no-latency
    python -m benchmarks.bench train --methods dobnet_n64 --num-envs 4096 16384 --device cuda
"""


# ------------------------------------------------------------------------------------------------ latency


LATENCY_CLOCKS = {"wall": time.perf_counter_ns, "thread": time.thread_time_ns}


def _median_us(fn: Callable[[], Any], calls: int, warmup: int, clock: str = "wall") -> dict:
    for _ in range(warmup):
        fn()
    times = []
    clock = LATENCY_CLOCKS[clock]
    for _ in range(calls):
        start = clock()
        fn()
        times.append(clock() - start)
    times.sort()
    return {"median_us": times[len(times) // 2] / 1e3, "p10_us": times[len(times) // 10] / 1e3,
            "p90_us": times[(len(times) * 9) // 10] / 1e3}


def latency_variants(cfg: Any, aoti: bool = True, compile_: bool = True, onnx: bool = True,
                     log: Callable[[str], None] = print) -> dict[str, Callable[[], Any]]:
    """name -> one control step at batch 1 (observation, previous action and hidden states in; action and next
    hidden states out; deterministic action), each variant feeding its own outputs back as the next state."""
    torch.manual_seed(0)
    env = make_method_env(cfg, num_envs=1)
    actor, _ = make_models(cfg, env)
    actor.eval()
    step = controller_from_actor(actor, env)
    gen = torch.Generator().manual_seed(0)
    inputs = [torch.randn(1, step.input_size(k), generator=gen) for k in step.input_names]
    hiddens = [torch.zeros(1, h) for _, h in step.actor.hidden_shapes]
    variants: dict[str, Callable[[], Any]] = {}

    # (1) the TorchRL policy on a tensordict (built once, inputs set each call), hidden states read from "next"
    td = TensorDict({k: v.clone() for k, v in zip(step.input_names, inputs)}, batch_size=[1])
    td.set("is_init", torch.zeros(1, 1, dtype=torch.bool))
    for k, (layers, h) in zip(step.hidden_names, step.actor.hidden_shapes):
        td.set(k, torch.zeros(1, layers, h))
    state = {"h": [h.unsqueeze(-2) for h in hiddens]}

    def torchrl_call():
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for k, v in zip(step.input_names, inputs):
                td.set(k, v)
            for k, h in zip(step.hidden_names, state["h"]):
                td.set(k, h)
            out = actor(td)
            state["h"] = [out.get(("next", k)) for k in step.hidden_names]
            return out.get("action")

    variants["TorchRL policy (eager, tensordict)"] = torchrl_call

    def feedback(fn):
        box = {"h": list(hiddens)}

        def call():
            out = fn(*inputs, *box["h"])
            box["h"] = list(out[1:])
            return out[0]

        return call

    def no_grad(fn):
        def call(*args):
            with torch.inference_mode():
                return fn(*args)

        return call

    variants["plain module (eager)"] = feedback(no_grad(step))
    program = export_program(step, batch=1, dynamic_batch=False)
    variants["torch.export program (.module())"] = feedback(no_grad(program.module()))
    if compile_:
        start = time.perf_counter()
        compiled = torch.compile(step, fullgraph=True, dynamic=False)
        with torch.inference_mode():
            compiled(*inputs, *hiddens)
        log(f"# torch.compile (inductor): {time.perf_counter() - start:.1f} s to compile")
        variants["torch.compile (inductor)"] = feedback(no_grad(compiled))
    if aoti:
        import tempfile

        try:
            from torch._inductor import aoti_compile_and_package, aoti_load_package

            start = time.perf_counter()
            path = aoti_compile_and_package(program, package_path=tempfile.mkdtemp() + "/controller_aoti.pt2")
            runner = aoti_load_package(path)
            log(f"# AOTInductor: {time.perf_counter() - start:.1f} s to compile and load")
            variants["AOTInductor (exported, compiled .pt2)"] = feedback(no_grad(runner))
        except Exception as err:  # a missing C++ toolchain, an unsupported op
            log(f"# AOTInductor unavailable: {type(err).__name__}: {str(err).splitlines()[0][:120]}")
    if onnx:
        try:
            import tempfile

            import onnxruntime  # noqa: F401

            path = export_onnx(step, tempfile.mkdtemp() + "/controller.onnx", dynamic_batch=False)
            session = onnx_session(path)
            names = step.input_names + step.hidden_names
            np_inputs = {n: t.numpy() for n, t in zip(step.input_names, inputs)}
            box = {"h": [h.numpy() for h in hiddens]}

            def onnx_call():
                feeds = dict(np_inputs)
                feeds.update(zip(names[len(step.input_names):], box["h"]))
                out = session.run(None, feeds)
                box["h"] = out[1:]
                return out[0]

            variants["ONNX (onnxruntime, 1 thread)"] = onnx_call
        except ImportError:
            log("# onnxruntime not installed: ONNX skipped (pip install -e .[export])")
    return variants


def bench_latency(cfg: Any, calls: int = 2000, warmup: int = 200, log: Callable[[str], None] = print,
                  clock: str = "wall", **kw) -> list[dict]:
    variants = latency_variants(cfg, log=log, **kw)
    rows = []
    for name, fn in variants.items():
        row = {"variant": name, **_median_us(fn, calls, warmup, clock)}
        rows.append(row)
        log(f"| {name} | {row['median_us']:,.1f} | {row['p10_us']:,.1f} | {row['p90_us']:,.1f} |")
    return rows


def _cmd_latency(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    rows = latency_table(args.method, calls=args.calls, warmup=args.warmup, clock=args.clock, threads=args.threads,
                         overrides=args.overrides, aoti=not args.no_aoti, compile_=not args.no_compile,
                         onnx=not args.no_onnx)
    _write_json(args, rows)
    return 0


def latency_table(method: str, calls: int, warmup: int, clock: str, threads: int, overrides=(), **variants) -> list:
    """Print the markdown latency table of `method`'s control step at batch 1 (header included); returns its rows.
    Shared by `bench latency` and the end of `bench train`."""
    cfg = compose([f"+method={method}", "env.num_envs=1", "logger=none"] + list(overrides))
    print(f"# {method} control-step latency at batch 1 (observer + controller, deterministic action, "
          f"recurrent state in/out), median of {calls} calls after {warmup}, threads={threads}, {clock} clock; "
          f"torch {torch.__version__}")
    print("| variant | median (us) | p10 (us) | p90 (us) |\n|---|---|---|---|")
    return bench_latency(cfg, calls=calls, warmup=warmup, clock=clock, **variants)


def add_latency_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "latency", help="one DOB-Net control step at batch 1: TorchRL policy, plain, compiled, exported, ONNX",
        description="Median latency (microseconds) of one control step at batch 1, recurrent state as explicit "
                    "inputs/outputs: the TorchRL policy on a tensordict; the plain module dobnet_trl.models.export "
                    "builds; torch.compile of it; the torch.export program; AOTInductor (the exported program "
                    "compiled to a .pt2 package); ONNX with onnxruntime.\n\n"
                    "    python -m benchmarks.bench latency\n"
                    "    python -m benchmarks.bench latency --method ra2c_xu --no-aoti --calls 5000",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--method", default="dobnet_n64")
    p.add_argument("--calls", type=int, default=2000)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-compile", action="store_true", help="skip torch.compile (tens of seconds to compile)")
    p.add_argument("--no-aoti", action="store_true", help="skip AOTInductor (tens of seconds to compile)")
    p.add_argument("--no-onnx", action="store_true")
    p.add_argument("--clock", choices=sorted(LATENCY_CLOCKS), default="wall",
                   help="wall: elapsed per call; thread: this thread's CPU time per call (steadier when shared)")
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*")
    p.set_defaults(func=_cmd_latency)

# -------------------------------------------------------------------------------------------------- clone
def bench_clone(make_cfg: Callable[[str], Any], methods, steps_timed: int = 5, clock: str = "process",
                log: Callable[[str], None] = print, learners: Sequence[int] = (1,)) -> list[dict]:
    """Per method: the two costs of a DAgger warm start (dobnet_trl/training/warm_start.py) at the config's env count,
    measured with warm_start's own pieces: one round's rollout (env.max_steps steps of every environment with the
    student and the teacher both evaluated: TeacherMix runs both on every step) and one cloning step (loss over
    `warm_start_minibatch_envs` whole episodes, backward, clip, Adam), the median of `steps_timed`.
    A warm start costs rounds x rollout + (epochs x sum over rounds r of ceil(num_envs r / minibatch) + polish x
    ceil(num_envs rounds / minibatch)) x step: scripts/reproduce.py's estimate of the DAgger stage.
    `learners`: also K learners in one process (train.learners=K, Population.warm_start): K x num_envs vehicles
    under one teacher, the stacked cloning step over K minibatches; "vs_one" is its cost over K = 1's."""
    from torchrl.modules.utils import get_primers_from_module

    from dobnet_trl.models.plain_actor import FastPolicy
    from dobnet_trl.training.population import population_cloning_step
    from dobnet_trl.training.stacked import PopulationPolicy, make_population
    from dobnet_trl.training.warm_start import TeacherMix, cloning_step, make_teacher, set_log_std

    timer = CLOCKS[clock]
    rows = []
    for method in methods:
        cfg = make_cfg(method)
        one: dict | None = None
        for k_count in learners:
            torch.manual_seed(0)
            num_envs = int(cfg.env.num_envs)
            env = make_method_env(cfg, num_envs=k_count * num_envs)
            pairs = [make_models(cfg, env) for _ in range(k_count)]
            if k_count == 1:
                actor = pairs[0][0]
                student = FastPolicy(actor)
            else:
                actor, _ = make_population([a for a, _ in pairs], [c for _, c in pairs], env.action_spec)
                student = PopulationPolicy(actor)
            teacher = make_teacher(str(cfg.train.warm_start), cfg, env)
            env.append_transform(get_primers_from_module(teacher))
            set_log_std(actor, float(cfg.train.warm_start_log_std))
            mix = TeacherMix(student, teacher)
            steps = int(cfg.env.max_steps)
            mix.teacher_rows = torch.arange(k_count * num_envs) % 2 == 0  # half each: both actors run anyway
            start = timer()
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                data = env.rollout(steps, mix, break_when_any_done=False)
            rollout_s = timer() - start
            minibatch = min(int(cfg.train.warm_start_minibatch_envs), num_envs)
            batch = torch.cat([data[k * num_envs:k * num_envs + minibatch] for k in range(k_count)], 0).clone()
            for key in hidden_keys(cfg.method):  # zero at every sequence start, as warm_start fits
                batch.set(key, torch.zeros_like(batch[key]))
            u_max = env.action_spec.space.high.reshape(-1, 3)[0].to(torch.float32)
            optimizer = torch.optim.Adam(actor.parameters(), lr=float(cfg.train.warm_start_lr),
                                         **({"fused": True} if k_count > 1 else {}))
            max_norm = float(cfg.train.warm_start_max_grad_norm)
            times = []
            for i in range(steps_timed + 1):  # the first is a warm-up
                start = timer()
                if k_count == 1:
                    cloning_step(actor, optimizer, batch, u_max, max_norm)
                else:
                    population_cloning_step(actor, optimizer, batch, u_max, max_norm, k_count)
                if i:
                    times.append(timer() - start)
            env.close()
            step_s = sorted(times)[len(times) // 2]
            row = {"method": method, "learners": k_count, "num_envs": num_envs, "steps": steps,
                   "teacher": str(cfg.train.warm_start), "rollout_s_per_round": rollout_s,
                   "minibatch_envs": minibatch, "cloning_step_s": step_s}
            if k_count == 1:
                one = row
            elif one is not None:
                row["vs_one"] = {"rollout": rollout_s / one["rollout_s_per_round"],
                                 "cloning_step": step_s / one["cloning_step_s"]}
            rows.append(row)
            ratio = (f" | {row['vs_one']['rollout']:.2f}x / {row['vs_one']['cloning_step']:.2f}x"
                     if "vs_one" in row else " | ")
            log(f"| {method} | {k_count} | {num_envs} | {steps} | {rollout_s:.2f} | {minibatch} | "
                f"{step_s * 1e3:.1f}{ratio} |")
    return rows


def _cmd_clone(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)

    def make_cfg(method: str):
        # the distillation recipe's DAgger settings (preset=distill), which the overrides may change
        return compose([f"+method={method}", "preset=distill", f"env.num_envs={args.num_envs}",
                        f"disturbance={args.disturbance}", "logger=none", "train.progress_bar=false",
                        f"threads={args.threads}"] + list(args.overrides))

    base = make_cfg(args.methods[0]).train
    print(f"# DAgger warm-start costs (teacher {base.warm_start}), disturbance={args.disturbance}, "
          f"threads={args.threads}, {args.clock} clock, cloning step = median of {args.steps}; "
          f"torch {torch.__version__}")
    print("| method | learners | num_envs per learner | steps | rollout s/round | minibatch envs per learner | "
          "cloning step (ms) | K learners vs one: rollout / step |\n|---|---|---|---|---|---|---|---|")
    rows = bench_clone(make_cfg, args.methods, steps_timed=args.steps, clock=args.clock, learners=args.learners)
    _write_json(args, rows)
    return 0


def add_clone_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("clone", help="DAgger warm-start costs: one round's rollout, one cloning step",
                              description=bench_clone.__doc__)
    p.add_argument("--methods", nargs="+",
                   default=["a2c", "hwa2c_x", "hwa2c_xu", "ra2c_x", "ra2c_xu", "dobnet_n3", "dobnet_n64"])
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=5, help="timed cloning steps (the median counts)")
    p.add_argument("--learners", type=int, nargs="+", default=[1],
                   help="learners per process (train.learners=K): e.g. --learners 1 3 adds the population's costs")
    p.add_argument("--disturbance", default="large")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--clock", choices=sorted(CLOCKS), default="process")
    p.add_argument("--json", default=None, help="also write the rows to this JSON file")
    p.add_argument("overrides", nargs="*", help="hydra overrides, e.g. train.warm_start_minibatch_envs=32")
    p.set_defaults(func=_cmd_clone)


# name -> function(subparsers) adding the sub-parser; later subcommands (train, latency) register here.
SUBCOMMANDS: dict[str, Callable[[argparse._SubParsersAction], None]] = {
    "env": add_env_parser,
    "train": add_train_parser,
    "latency": add_latency_parser,
    "clone": add_clone_parser,
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench", description="dobnet-trl benchmarks")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="{" + ",".join(SUBCOMMANDS) + "}")
    for add in SUBCOMMANDS.values():
        add(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
