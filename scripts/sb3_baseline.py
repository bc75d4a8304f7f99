"""Stable-Baselines3 on the gymnasium id (dobnet_trl/AUVStationKeeping-v0, normalised actions), scored with the
comparison's metric: the check that our own methods are the better choice (docs/guide/stable-baselines3.md).

    pip install -e ".[sb3]"
    python scripts/sb3_baseline.py --algo ppo --disturbance large --max-wall-s 1140       # train, save, evaluate
    python scripts/sb3_baseline.py --eval-only runs/sb3/ppo-large-s0                      # evaluate a saved model
    python scripts/sb3_baseline.py --help                                                 # every hyperparameter

Training runs on the gymnasium id through SB3's own vec env (make_vec_env + VecNormalize of observations and
rewards). Evaluation does not use the id: the comparison draws its 100 seeded episodes as ONE batch of vehicles
(`evaluate`: AUVEnv with num_envs=100, seed=1000), which 100 single-vehicle resets cannot reproduce. So the trained
policy drives that same batched env here (the id's observation and physics are the batched env's, tested step
for step in tests/test_gym.py), and the JSON records the realisation fingerprint and whether it equals the one of
the comparison's results/<scenario>/*.json. The metrics are evaluate.distance_metrics, the table's own.

Every option is validated before Stable-Baselines3 is imported or anything is trained, so a typo costs nothing.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any, Callable

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from dobnet_trl.config import group_choices  # noqa: E402  (after the path: the script runs from a checkout)
from dobnet_trl.gym_registration import GYM_ID  # noqa: E402

ALGOS = ("ppo", "sac")
# The comparison's evaluation (docs/results.md): 100 episodes from seed 1000.
EVAL_EPISODES, EVAL_SEED = 100, 1000
MODEL_FILE, NORM_FILE, CONFIG_FILE = "model.zip", "vecnormalize.pkl", "config.json"
# SB3's own MlpPolicy defaults: PPO's small tanh MLP, SAC's wider ReLU one.
NET_DEFAULTS = {"ppo": "64,64", "sac": "256,256"}
ACTIVATION_DEFAULTS = {"ppo": "tanh", "sac": "relu"}


# ------------------------------------------------------------------------------------------------- options
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sb3_baseline.py", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description=f"Train Stable-Baselines3 PPO or SAC on {GYM_ID} (normalized_actions=True) and score it on the "
                    "comparison's seeded episodes (median distance over steps 101-200).")
    p.add_argument("--algo", choices=ALGOS, default="ppo")
    p.add_argument("--disturbance", choices=group_choices("disturbance"), default="large",
                   help="training scenario (the paper's: large, small)")
    p.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                   help="hydra override for the env, training and evaluation alike, e.g. disturbance.path=rec.csv "
                        "(repeatable)")
    p.add_argument("--timesteps", type=int, default=2_500_000,
                   help="environment frames to train (the measured PPO run: ~2,150 frames/s on one shared thread "
                        "here, ~19 min; SAC: ~105 frames/s once it learns)")
    p.add_argument("--max-wall-s", type=float, default=0.0,
                   help="stop training after this many seconds even if --timesteps is not reached (0: no limit); "
                        "the JSON records the frames actually trained")
    p.add_argument("--n-envs", type=int, default=8, help="vehicles in SB3's vec env (one gymnasium env each)")
    p.add_argument("--vec-env", choices=("dummy", "subproc"), default="dummy",
                   help="subproc: one process per env, worth it only with a spare core per env")
    p.add_argument("--seed", type=int, default=0, help="training seed (env i resets with seed + i)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest for these small networks)")
    p.add_argument("--device", default="cpu", help="torch device of the networks")

    g = p.add_argument_group("both algorithms")
    g.add_argument("--learning-rate", type=float, default=3e-4)
    g.add_argument("--gamma", type=float, default=0.99,
                   help="discount: 0.99 = a 100-step (5 s) horizon, half an episode, as our own recipe")
    g.add_argument("--batch-size", type=int, default=256, help="minibatch size")
    g.add_argument("--net-arch", default=None,
                   help="hidden sizes of actor and critic, comma-separated (default: SB3's per algorithm, "
                        f"{NET_DEFAULTS})")
    g.add_argument("--activation", choices=("tanh", "relu"), default=None,
                   help=f"hidden activation (default: SB3's per algorithm, {ACTIVATION_DEFAULTS})")
    g.add_argument("--norm-obs", action=argparse.BooleanOptionalAction, default=True,
                   help="VecNormalize observations (positions ~1 m and velocities ~0.5 m/s differ in scale)")
    g.add_argument("--norm-reward", action=argparse.BooleanOptionalAction, default=True,
                   help="VecNormalize rewards (the quadratic cost spans 1e-4 to 3 per step)")
    g.add_argument("--clip-obs", type=float, default=10.0)

    g = p.add_argument_group("PPO")
    g.add_argument("--n-steps", type=int, default=256,
                   help="steps per env per rollout: 256 x 8 envs = 2048 frames, ~10 episodes, per update")
    g.add_argument("--n-epochs", type=int, default=10)
    g.add_argument("--gae-lambda", type=float, default=0.95)
    g.add_argument("--clip-range", type=float, default=0.2)
    g.add_argument("--ent-coef", type=float, default=0.0,
                   help="no entropy bonus: the dense reward gives the gradient, and the evaluation is deterministic")
    g.add_argument("--vf-coef", type=float, default=0.5)
    g.add_argument("--max-grad-norm", type=float, default=0.5)
    g.add_argument("--log-std-init", type=float, default=-0.5,
                   help="initial log std of the Gaussian in [-1, 1] action units (0 = std 1: mostly saturated "
                        "random thrust at the start)")

    g = p.add_argument_group("SAC")
    g.add_argument("--buffer-size", type=int, default=300_000)
    g.add_argument("--learning-starts", type=int, default=5_000, help="random-action frames before the first update")
    g.add_argument("--tau", type=float, default=0.005)
    g.add_argument("--train-freq", type=int, default=1, help="env steps (of every env) between updates")
    g.add_argument("--gradient-steps", type=int, default=-1,
                   help="gradient steps per update; -1: one per frame collected (n_envs per env step), SAC's usual "
                        "1:1 ratio at any --n-envs")
    g.add_argument("--sac-ent-coef", default="auto", help="'auto' (tuned to the target entropy) or a number")

    g = p.add_argument_group("outputs and evaluation")
    g.add_argument("--model-dir", type=Path, default=None,
                   help="where the model, its VecNormalize statistics and options go "
                        "(default runs/sb3/{algo}-{disturbance}-s{seed})")
    g.add_argument("--out", type=Path, default=None,
                   help="metrics JSON (default results/sb3/{algo}-{disturbance}.json)")
    g.add_argument("--overwrite", action="store_true", help="replace an existing --out / --model-dir")
    g.add_argument("--eval-only", type=Path, default=None, metavar="MODEL_DIR",
                   help="evaluate a saved model directory instead of training")
    g.add_argument("--eval-disturbance", choices=group_choices("disturbance"), default=None,
                   help="evaluation scenario (default: the training one; e.g. collected for a large model)")
    g.add_argument("--eval-episodes", type=int, default=EVAL_EPISODES)
    g.add_argument("--eval-seed", type=int, default=EVAL_SEED)
    g.add_argument("--log-every", type=int, default=100_000, help="print a progress line every this many frames")
    return p


def _net_arch(text: str) -> list[int]:
    try:
        sizes = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        sizes = []
    if not sizes or any(s < 1 for s in sizes):
        raise ValueError(f"--net-arch must be positive integers separated by commas (e.g. 64,64), got {text!r}")
    return sizes


def validate(args: argparse.Namespace) -> None:
    """Every check that needs no training: raise ValueError with the option's name and the fix."""
    checks = [
        (args.timesteps >= 1, f"--timesteps must be >= 1, got {args.timesteps}"),
        (args.max_wall_s >= 0, f"--max-wall-s must be >= 0 (0: no limit), got {args.max_wall_s}"),
        (args.n_envs >= 1, f"--n-envs must be >= 1, got {args.n_envs}"),
        (args.threads >= 1, f"--threads must be >= 1, got {args.threads}"),
        (args.learning_rate > 0, f"--learning-rate must be > 0, got {args.learning_rate}"),
        (0 < args.gamma <= 1, f"--gamma must be in (0, 1], got {args.gamma}"),
        (args.batch_size >= 1, f"--batch-size must be >= 1, got {args.batch_size}"),
        (args.clip_obs > 0, f"--clip-obs must be > 0, got {args.clip_obs}"),
        (args.eval_episodes >= 1, f"--eval-episodes must be >= 1, got {args.eval_episodes}"),
        (args.log_every >= 1, f"--log-every must be >= 1, got {args.log_every}"),
    ]
    if args.algo == "ppo":
        rollout = args.n_steps * args.n_envs
        checks += [
            (args.n_steps >= 2, f"--n-steps must be >= 2 (GAE needs a next step), got {args.n_steps}"),
            (args.n_epochs >= 1, f"--n-epochs must be >= 1, got {args.n_epochs}"),
            (0 <= args.gae_lambda <= 1, f"--gae-lambda must be in [0, 1], got {args.gae_lambda}"),
            (args.clip_range > 0, f"--clip-range must be > 0, got {args.clip_range}"),
            (args.batch_size <= rollout, f"--batch-size {args.batch_size} is larger than a rollout "
                                         f"(--n-steps x --n-envs = {rollout}): lower it or collect more steps"),
        ]
    else:
        checks += [
            (args.buffer_size >= args.batch_size, f"--buffer-size {args.buffer_size} must hold at least one "
                                                  f"--batch-size ({args.batch_size})"),
            (args.learning_starts >= 0, f"--learning-starts must be >= 0, got {args.learning_starts}"),
            (0 < args.tau <= 1, f"--tau must be in (0, 1], got {args.tau}"),
            (args.train_freq >= 1, f"--train-freq must be >= 1, got {args.train_freq}"),
            (args.gradient_steps >= 1 or args.gradient_steps == -1,
             f"--gradient-steps must be >= 1, or -1 (one per frame), got {args.gradient_steps}"),
        ]
        if args.sac_ent_coef != "auto":
            try:
                ok = float(args.sac_ent_coef) > 0
            except ValueError:
                ok = False
            checks.append((ok, f"--sac-ent-coef must be 'auto' or a positive number, got {args.sac_ent_coef!r}"))
    for ok, message in checks:
        if not ok:
            raise ValueError(message)
    _net_arch(args.net_arch)
    if args.eval_only is not None:
        if not (args.eval_only / MODEL_FILE).is_file():
            raise ValueError(f"--eval-only {args.eval_only}: no {MODEL_FILE} there (a --model-dir of this script)")
    elif args.model_dir.exists() and any(args.model_dir.iterdir()) and not args.overwrite:
        raise ValueError(f"--model-dir {args.model_dir} is not empty: choose another one or add --overwrite")
    if args.out.exists() and not args.overwrite:
        raise ValueError(f"--out {args.out} exists: choose another path or add --overwrite")


def resolve_paths(args: argparse.Namespace) -> None:
    """Defaults that depend on other options (the algorithm's network; an --eval-only model's own algo and
    scenario)."""
    if args.eval_only is not None and (args.eval_only / CONFIG_FILE).is_file():
        saved = json.loads((args.eval_only / CONFIG_FILE).read_text())
        args.algo, args.disturbance = saved["algo"], saved["disturbance"]
        args.override = args.override or saved.get("override", [])
    args.net_arch = args.net_arch or NET_DEFAULTS[args.algo]
    args.activation = args.activation or ACTIVATION_DEFAULTS[args.algo]
    if args.model_dir is None:
        args.model_dir = args.eval_only or REPO / "runs" / "sb3" / f"{args.algo}-{args.disturbance}-s{args.seed}"
    if args.out is None:
        scenario = args.eval_disturbance or args.disturbance
        suffix = "" if scenario == args.disturbance else f"-on-{scenario}"
        args.out = REPO / "results" / "sb3" / f"{args.algo}-{args.disturbance}{suffix}.json"


def hyperparameters(args: argparse.Namespace) -> dict[str, Any]:
    """The algorithm's keyword arguments, as recorded in the JSON (policy_kwargs spelled out)."""
    common = dict(learning_rate=args.learning_rate, gamma=args.gamma, batch_size=args.batch_size,
                  policy_kwargs=dict(net_arch=_net_arch(args.net_arch), activation_fn=args.activation))
    if args.algo == "ppo":
        common["policy_kwargs"]["log_std_init"] = args.log_std_init
        return dict(common, n_steps=args.n_steps, n_epochs=args.n_epochs, gae_lambda=args.gae_lambda,
                    clip_range=args.clip_range, ent_coef=args.ent_coef, vf_coef=args.vf_coef,
                    max_grad_norm=args.max_grad_norm)
    ent = args.sac_ent_coef if args.sac_ent_coef == "auto" else float(args.sac_ent_coef)
    return dict(common, buffer_size=args.buffer_size, learning_starts=args.learning_starts, tau=args.tau,
                train_freq=args.train_freq, gradient_steps=args.gradient_steps, ent_coef=ent)


# ------------------------------------------------------------------------------------------------- SB3
def env_kwargs(disturbance: str, overrides: list[str]) -> dict[str, Any]:
    return dict(disturbance=disturbance, normalized_actions=True, overrides=list(overrides))


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Train, save model + VecNormalize statistics + options in args.model_dir; the training record."""
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    vec_cls = SubprocVecEnv if args.vec_env == "subproc" else DummyVecEnv
    venv = make_vec_env(GYM_ID, n_envs=args.n_envs, seed=args.seed, vec_env_cls=vec_cls,
                        env_kwargs=env_kwargs(args.disturbance, args.override))
    # Monitor sits inside VecNormalize, so the logged episode returns are the env's own (unnormalised) returns.
    venv = VecNormalize(venv, norm_obs=args.norm_obs, norm_reward=args.norm_reward, clip_obs=args.clip_obs,
                        gamma=args.gamma)
    kwargs = hyperparameters(args)
    kwargs["policy_kwargs"] = dict(kwargs["policy_kwargs"],
                                   activation_fn={"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[args.activation])
    algo_cls = PPO if args.algo == "ppo" else SAC
    model = algo_cls("MlpPolicy", venv, seed=args.seed, device=args.device, verbose=0, **kwargs)

    curve: list[dict[str, float]] = []
    start = time.perf_counter()

    class Progress(BaseCallback):
        """Progress lines and the learning curve; stops at --max-wall-s (checked every step: it is cheap)."""

        def __init__(self) -> None:
            super().__init__()
            self.next_log = args.log_every
            self.stopped_by_wall = False

        def _record(self) -> None:
            returns = [ep["r"] for ep in self.model.ep_info_buffer]
            wall = time.perf_counter() - start
            point = dict(frames=int(self.num_timesteps), wall_s=round(wall, 1),
                         episode_return_mean=round(sum(returns) / len(returns), 3) if returns else None)
            curve.append(point)
            print(f"sb3 {args.algo}: {point['frames']:,} frames, {wall:.0f} s "
                  f"({point['frames'] / max(wall, 1e-9):.0f} frames/s), mean return of the last "
                  f"{len(returns)} episodes {point['episode_return_mean']}", flush=True)

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_log:
                self._record()
                self.next_log += args.log_every
            if args.max_wall_s and time.perf_counter() - start >= args.max_wall_s:
                self.stopped_by_wall = True
                return False
            return True

    progress = Progress()
    model.learn(total_timesteps=args.timesteps, callback=progress)
    wall = time.perf_counter() - start
    if not curve or curve[-1]["frames"] != model.num_timesteps:
        progress._record()
    args.model_dir.mkdir(parents=True, exist_ok=True)
    model.save(args.model_dir / MODEL_FILE)
    venv.save(str(args.model_dir / NORM_FILE))
    options = dict(algo=args.algo, disturbance=args.disturbance, override=args.override, seed=args.seed,
                   hyperparameters=hyperparameters(args))
    (args.model_dir / CONFIG_FILE).write_text(json.dumps(options, indent=2))
    venv.close()
    return dict(
        frames=int(model.num_timesteps), requested_frames=args.timesteps, wall_s=round(wall, 1),
        frames_per_s=round(model.num_timesteps / wall, 1), stopped_by_wall_limit=progress.stopped_by_wall,
        max_wall_s=args.max_wall_s, n_envs=args.n_envs, vec_env=args.vec_env, seed=args.seed, threads=args.threads,
        device=args.device, vec_normalize=dict(norm_obs=args.norm_obs, norm_reward=args.norm_reward,
                                               clip_obs=args.clip_obs),
        hyperparameters=hyperparameters(args), curve=curve,
    )


def load_predictor(model_dir: Path, algo: str, disturbance: str, overrides: list[str]) -> Callable:
    """obs [N, 6] (raw) -> deterministic normalised action [N, 3], through the saved VecNormalize statistics."""
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    model = (PPO if algo == "ppo" else SAC).load(model_dir / MODEL_FILE, device="cpu")
    norm = None
    if (model_dir / NORM_FILE).is_file():  # VecNormalize.load needs a venv of the same spaces
        norm = VecNormalize.load(str(model_dir / NORM_FILE), make_vec_env(GYM_ID, n_envs=1,
                                                                           env_kwargs=env_kwargs(disturbance, overrides)))
        norm.training, norm.norm_reward = False, False

    def predict(obs):
        action, _ = model.predict(norm.normalize_obs(obs) if norm is not None else obs, deterministic=True)
        return action  # clipped to [-1, 1] by predict (PPO) or squashed (SAC)

    return predict


# ------------------------------------------------------------------------------------------------- evaluation
def comparison_reference(disturbance: str, episodes: int, seed: int) -> Path | None:
    """A JSON of the comparison (results/<scenario>/) on the same scenario, episodes and seed, if one is there."""
    folder = REPO / "results" / disturbance
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            content = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if (content.get("realisation_sha256") and content.get("episodes") == episodes
                and content.get("seed") == seed and content.get("disturbance") == disturbance):
            return path
    return None


def evaluate(predict: Callable, disturbance: str, episodes: int, seed: int, overrides: list[str]) -> dict[str, Any]:
    """The comparison's evaluation of a numpy policy: the same batched, seeded realisations and metrics."""
    import numpy as np
    import torch

    from dobnet_trl.config import compose
    from dobnet_trl.envs import make_env_from_config
    from dobnet_trl.evaluation.evaluate import distance_metrics, realisation_fingerprint

    cfg = compose([f"disturbance={disturbance}", *overrides])
    env = make_env_from_config(cfg, num_envs=episodes, seed=seed, history=False)  # no policy here reads history
    base = env.base_env
    u_max = base.params.u_max.to(torch.float32)

    def policy(td):
        action = np.asarray(predict(td["observation"].numpy()), dtype=np.float32)
        return td.set("action", torch.from_numpy(action) * u_max)  # the id's normalised action, scaled inside

    td0 = env.reset()
    realisation = base.episode_realisation()
    start = time.perf_counter()
    with torch.no_grad():
        rollout = env.rollout(base.max_steps, policy, auto_reset=False, tensordict=td0, break_when_any_done=False)
    wall = time.perf_counter() - start
    distance = rollout["next", "observation"][..., :3].norm(dim=-1)
    if not torch.isfinite(distance).all():
        raise FloatingPointError("the SB3 policy produced non-finite states")
    metrics = distance_metrics(distance)
    key = next(k for k in metrics["distance"] if k.startswith("steps_101_"))
    # The brief's reading of the metric, beside the table's pooled one: each episode's median, then their median.
    metrics["episode_median_distance_" + key] = float(distance[:, 100:].double().median(1).values.median())
    ret = rollout["next", "reward"].sum((-2, -1))
    sha = realisation_fingerprint(realisation)
    reference = comparison_reference(disturbance, episodes, seed)
    same = None if reference is None else json.loads(reference.read_text())["realisation_sha256"] == sha
    metrics.update(disturbance=disturbance, episodes=episodes, seed=seed, realisation_sha256=sha,
                   same_realisations_as=str(reference.relative_to(REPO)) if same else None,
                   realisations_match_comparison=same,
                   return_mean=float(ret.mean()), return_median=float(ret.median()),
                   action_saturation_fraction=float((rollout["next", "applied_action"].abs() >= u_max - 1e-3)
                                                    .float().mean()),
                   eval_wall_time_s=round(wall, 2))
    return metrics


def summary_line(result: dict[str, Any]) -> str:
    key = next(k for k in result["distance"] if k.startswith("steps_101_"))
    same = {True: "the comparison's realisations", False: "NOT the comparison's realisations",
            None: "no comparison JSON to check the realisations against"}[result["realisations_match_comparison"]]
    text = (f"sb3 {result['algo']} ({result['train_disturbance']}) on {result['disturbance']}: median d "
            f"{key.replace('steps_', 'steps ').replace('_', '-')} {result['distance'][key]['median']:.3f} m "
            f"(episode medians' median {result['episode_median_distance_' + key]:.3f} m), return "
            f"{result['return_mean']:.1f}; {result['episodes']} episodes, seed {result['seed']}, {same}")
    training = result.get("training")
    if training:
        text += (f"; trained {training['frames']:,} frames in {training['wall_s']:.0f} s "
                 f"({training['threads']} thread{'s' if training['threads'] > 1 else ''})")
    return text


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        resolve_paths(args)
        validate(args)
    except ValueError as error:
        parser.error(str(error))  # usage + the message, exit 2, before SB3 is imported
    import torch

    torch.set_num_threads(args.threads)
    try:
        import stable_baselines3
    except ImportError:
        parser.exit(2, "sb3_baseline.py: Stable-Baselines3 is not installed: pip install -e \".[sb3]\"\n")
    training = train(args) if args.eval_only is None else None
    predict = load_predictor(args.model_dir, args.algo, args.disturbance, args.override)
    scenario = args.eval_disturbance or args.disturbance
    result = evaluate(predict, scenario, args.eval_episodes, args.eval_seed, args.override)
    result.update(method=f"sb3_{args.algo}", algo=args.algo, gym_id=GYM_ID, normalized_actions=True,
                  train_disturbance=args.disturbance, override=args.override,
                  model_dir=str(args.model_dir.resolve().relative_to(REPO)) if args.model_dir.resolve()
                  .is_relative_to(REPO) else str(args.model_dir),
                  command="python scripts/sb3_baseline.py " + " ".join(argv if argv is not None else sys.argv[1:]),
                  versions=dict(stable_baselines3=stable_baselines3.__version__, torch=torch.__version__,
                                python=platform.python_version()))
    if training is not None:
        result["training"] = training
    elif (args.model_dir / CONFIG_FILE).is_file():
        result["training_options"] = json.loads((args.model_dir / CONFIG_FILE).read_text())
    from dobnet_trl.evaluation.evaluate import write_json_atomic

    write_json_atomic(args.out, result, overwrite=args.overwrite)
    print(summary_line(result))
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
