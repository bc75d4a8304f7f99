"""Ablation of the speed changes of issue 6, interleaved in one process (process clock, 1 thread): each change
switched off alone, all switched off (session 1), and the plain-PyTorch yardstick. Monkeypatches the project's
classes, so run it on its own, from the repository root: `python -m benchmarks.speed_ablation 16 256` (num_envs
list). Output: docs/design/speed-notes.md."""
import sys, time, torch
torch.set_num_threads(1)
from tensordict.nn import TensorDictModule
from torchrl.envs import TransformedEnv
from torchrl.objectives import A2CLoss
from dobnet_trl.config import compose
from dobnet_trl import checkpoints, models as M
from dobnet_trl.training.builders import make_optimizer
from dobnet_trl.envs.transforms import LeanTransformedEnv
from benchmarks.bench import ProjectA2C, PlainA2C

FAST_WRITE = M.TDModule._write_to_tensordict
LEAN_STEP = LeanTransformedEnv.step

def configure(p, lean_env=True, lean_step=True, no_from_any=True, functional=False):
    M.TDModule._write_to_tensordict = FAST_WRITE if no_from_any else TensorDictModule._write_to_tensordict
    checkpoints.ResetRNGRecorder.lean_safe = lean_env
    p.env.__dict__.pop("_lean_cache", None)
    LeanTransformedEnv.step = LEAN_STEP if lean_step else TransformedEnv.step
    p.loss_module = p.losses[functional]

VARIANTS = {
    "all (now)": {},
    "without lean env (P2)": {"lean_env": False, "lean_step": False},
    "without lean step override": {"lean_step": False},
    "without TDModule (P3)": {"no_from_any": False},
    "A2CLoss functional=True": {"functional": True},
    "none of them (session 1)": {"lean_env": False, "lean_step": False, "no_from_any": False, "functional": True},
}
for n in [int(a) for a in sys.argv[1:]]:
    cfg = compose(["+method=dobnet_n64", f"env.num_envs={n}", "logger=none", "train.progress_bar=false"])
    projects = {}
    for name in VARIANTS:
        p = ProjectA2C(cfg, n, 0)
        t = cfg.train
        p.losses = {False: p.loss_module, True: A2CLoss(actor_network=p.actor, critic_network=p.critic,
                    entropy_coeff=float(t.entropy_coeff), critic_coeff=float(t.critic_coeff),
                    loss_critic_type=str(t.loss_critic_type), functional=True)}
        p.optimizer = make_optimizer(cfg, p.losses[False])
        projects[name] = p
    plain = PlainA2C(cfg, n, 0)
    per = max(2, int(60000 / (n * 20)))  # updates per round
    best = {k: float("inf") for k in list(VARIANTS) + ["plain"]}
    for name, p in projects.items():
        configure(p, **VARIANTS[name]); p.update()
    plain.update()
    for r in range(3):
        for name, p in projects.items():
            configure(p, **VARIANTS[name])
            t0 = time.process_time()
            for _ in range(per): p.update()
            best[name] = min(best[name], (time.process_time() - t0) / per)
        t0 = time.process_time()
        for _ in range(per): plain.update()
        best["plain"] = min(best["plain"], (time.process_time() - t0) / per)
    configure(projects["all (now)"])
    print(f"\n| variant (num_envs {n}) | frames/s | vs now | of plain |\n|---|---|---|---|")
    for name, sec in best.items():
        print(f"| {name} | {n * 20 / sec / 1e3:.1f} k | {best['all (now)'] / sec:.2f}x | {best['plain'] / sec:.2f}x |")
    for p in projects.values(): p.close()
