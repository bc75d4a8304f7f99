"""Benchmarks: `python -m dobnet_trl.bench SUBCOMMAND [options]`.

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

    python -m dobnet_trl.bench env                          # num_envs 1 16 256 4096, 400 steps, best of 3
    python -m dobnet_trl.bench env --num-envs 256 --steps 1000 --repeats 5 --clock process env.substeps=2
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any, Callable

import torch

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


CLOCKS = {"wall": time.perf_counter, "process": time.process_time}


def _time_loop(step_fn: Callable[[int], None], steps: int, clock: Callable[[], float] = time.perf_counter) -> float:
    start = clock()
    for i in range(steps):
        step_fn(i)
    return clock() - start


def _env_variants(cfg: Any, num_envs: int, steps: int, warmup: int, seed: int, history: bool, plain_history: bool):
    """name -> (prepare() -> step_fn) for one num_envs; every variant sees the same action sequence."""
    from dobnet_trl.envs import AUVEnv, make_env_from_config

    gen = torch.Generator().manual_seed(seed + 1)
    u_max = float(max(cfg.env.u_max)) if hasattr(cfg.env.u_max, "__len__") else float(cfg.env.u_max)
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
    from dobnet_trl.config import compose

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
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"args": vars(args) | {"func": None}, "rows": rows}, handle, indent=2)
    return 0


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


# name -> function(subparsers) adding the sub-parser; later subcommands (train, latency) register here.
SUBCOMMANDS: dict[str, Callable[[argparse._SubParsersAction], None]] = {"env": add_env_parser}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m dobnet_trl.bench", description="dobnet-trl benchmarks")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="{" + ",".join(SUBCOMMANDS) + "}")
    for add in SUBCOMMANDS.values():
        add(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
