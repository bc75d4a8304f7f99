"""Control-step cost of the model-based methods and DOB-Net: CPU time of the policy call per control step,
over the first STEPS steps of a `large` episode (15 re-plans of the predictive MPC), at batch 1 and at batch 100
(one torch thread; thread CPU time, steadier than wall-clock when other jobs share the machine). The oracle is
not re-run: its row is the recorded whole-episode plan time of results/large/trajopt.json (wall-clock, 100
episodes) divided by the 200 steps it serves.

    python scripts/control_cost.py   # -> results/bench/control_cost.{json,md}
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from dobnet_trl.config import compose
from dobnet_trl.envs import make_env_from_config

OUT = Path(__file__).resolve().parent.parent / "results" / "bench"
METHODS = ("rise", "dobc", "predictive_mpc", "dobnet_n64", "trajopt")
STEPS = 60


class Timed(TensorDictModuleBase):
    """Wraps a policy and records the thread CPU time of every call."""

    def __init__(self, policy):
        super().__init__()
        self.policy, self.in_keys, self.out_keys = policy, policy.in_keys, policy.out_keys
        self.times: list[float] = []

    def forward(self, td):
        t0 = time.thread_time()
        out = self.policy(td)
        self.times.append(time.thread_time() - t0)
        return out


def step_cost(method: str, batch: int) -> dict:
    cfg = compose([f"+method={method}", "disturbance=large"])
    env = make_env_from_config(cfg, num_envs=batch, seed=1000, history=method == "dobnet_n64")
    if method == "trajopt":
        if batch != 100:
            return {"note": "not measured"}
        solve = json.loads((OUT.parent / "large" / "trajopt.json").read_text())["oracle_solve_time_s"]
        return {"ms_per_step_mean": 1e3 * solve / 200, "note": "recorded whole-episode plan (wall-clock) / 200"}
    from dobnet_trl.control.policies import make_policy

    policy = Timed(make_policy(cfg, env))
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        env.rollout(STEPS, policy, auto_reset=False, tensordict=td, break_when_any_done=False)
    t = torch.tensor(policy.times[1:]) * 1e3  # the first call builds lazily
    return {"ms_per_step_mean": float(t.mean()), "ms_per_step_median": float(t.median()),
            "ms_per_step_max": float(t.max())}


def main() -> None:
    torch.set_num_threads(1)
    rows = {m: {str(b): step_cost(m, b) for b in (1, 100)} for m in METHODS}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "control_cost.json").write_text(json.dumps(rows, indent=2))
    lines = ["| method | batch 1: mean (median) [ms/step] | batch 100: mean (median) [ms/step] |", "|---|---|---|"]
    for m, r in rows.items():
        cell = lambda x: "-" if "ms_per_step_mean" not in x else f"{x['ms_per_step_mean']:.2f}" + (  # noqa: E731
            f" ({x['ms_per_step_median']:.2f})" if "ms_per_step_median" in x else "")
        lines.append(f"| {m} | {cell(r['1'])} | {cell(r['100'])} |")
    (OUT / "control_cost.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
