"""Warm start of a learned method from a teacher controller: DAgger, then the usual RL (`train.warm_start=NAME`).

Why: the predictive MPC (`+method=predictive_mpc`, docs/design/predictive-mpc.md) holds `large` at 0.07 m with only the
observation and its own past actions, i.e. with exactly what DOB-Net's actor reads. So a DOB-Net can in principle
represent a controller that good; RL from scratch does not find it within the budget (docs/experiments/training-recipe-study.md).
The paper's authors pre-trained a base controller on trajectory-optimisation solutions for the same reason.

DAgger (Ross et al. 2011) rather than plain behaviour cloning: a clone trained only on the teacher's own states
drifts into states the teacher never visits, where it was never taught. Here every round runs one episode per
environment; in a fraction `teacher_fraction` of the environments the teacher acts (decaying by
`teacher_fraction_decay` per round), in the others the student, with its exploration noise, so the labelled states
are the ones the student (and RL after it) visits. Every visited step is labelled with the teacher's action
(the teacher follows the applied actions through its observer, so its state is right under either actor). The
student's mean action is fitted to the label by mean squared error in thrust-limit units, over whole episodes
(the GRUs see each sequence from its start), on the data of all rounds so far.

The actor's log std is set to `log_std` before the first round: RL then starts from a near-deterministic clone
instead of the initial std of 1 u_max, which would hide the clone under noise. The critic is untouched here; the
first `critic_updates` RL updates then train only the critic (dobnet_trl.training.loop), so that the first policy updates do not
follow a random critic's advantages.

After the last round, `polish_epochs` more passes over all rounds' data with the learning rate annealed linearly
to 0 (no new episodes). Why: the cloning loss is still falling after 60 rounds (0.026 at round 60 on `large`, the
student still improving), i.e. the clone is under-fitted, not short of data; and the rounds' training cost grows
with the square of their number (every round re-trains on all data so far), while the polish is linear.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import set_recurrent_mode
from torchrl.modules.utils import get_primers_from_module

from dobnet_trl.checkpoints import TrainingError, load_checkpoint, save_checkpoint
from dobnet_trl.config import flatten, method_config
from dobnet_trl.control.controllers import params_and_dt, controller_from_method_cfg
from dobnet_trl.envs.perturb import TRUE_OBSERVATION
from dobnet_trl.models.plain_actor import FastPolicy

ScalarLog = Callable[[int, str, float, int], None]  # log(learner k, name, value, step)

__all__ = ["TEACHERS", "WarmStartResult", "make_teacher", "TeacherMix", "set_log_std", "cloning_errors",
           "cloning_loss", "cloning_step", "warm_start", "dagger", "warm_record", "warm_start_source"]

# Teachers: classical controllers that read only what the learned actor reads (observation, previous applied
# action, own state). The oracle (trajopt) reads the future disturbance: cloning it would teach a causal network
# to guess the future from nothing, so it is not offered.
TEACHERS = ("predictive_mpc", "dobc", "rise")


@dataclass
class WarmStartResult:
    frames: int = 0                      # env frames the warm start used (teacher and student steps alike)
    rounds: int = 0
    seconds: float = 0.0
    history: list[dict] = field(default_factory=list)  # per round: loss, the student's median distance 101-200...


def _short(value, limit: int = 160) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + " ..."


def warm_start_source(path: str, method: str) -> tuple[dict, dict]:
    """(actor state_dict, warm-start record) of the checkpoint train.warm_start_from names: RL then starts from its
    actor, and the record (the clone's teacher, frames, rounds) comes along with where it came from."""
    source = load_checkpoint(path)
    if source["cfg"]["method"]["name"] != method:
        raise TrainingError(f"train.warm_start_from={path} holds method {source['cfg']['method']['name']!r}, "
                            f"not {method!r}")
    record = {**(source.get("warm_start") or {}), "from": str(path), "from_frames": int(source["frames"])}
    return source["actor"], record


def make_teacher(name: str, cfg: DictConfig, env) -> TensorDictModuleBase:
    """The classical controller `conf/method/<name>.yaml` for env's vehicle model (its shipped settings)."""
    if name not in TEACHERS:
        raise ValueError(f"train.warm_start must be null or one of {', '.join(TEACHERS)}, got {name!r}")
    method = method_config(name)
    params, dt, device = params_and_dt(cfg, env)
    return controller_from_method_cfg(method, params, dt, cfg.env).to(device)


def teacher_reads_true_state(cfg: DictConfig, env) -> bool:
    """train.teacher_true_state, where the training env corrupts the sensors (train.domain_randomization's noise or
    delay write the true state beside them as "true_observation"). A checkpoint from before the key: False, as then."""
    return bool(cfg.train.get("teacher_true_state", False)) and TRUE_OBSERVATION in env.observation_spec.keys()


class TeacherMix(TensorDictModuleBase):
    """Runs the student and the teacher on every step; applies the teacher's action on the rows of
    `teacher_rows` ([N] bool) and the student's elsewhere; writes the teacher's action as "teacher_action".
    `true_state`: the teacher reads the true state ("true_observation") where the student reads its noisy or late
    sensors ("observation"), a privileged teacher (Chen et al. 2019, "Learning by cheating")."""

    def __init__(self, student: TensorDictModuleBase, teacher: TensorDictModuleBase, true_state: bool = False):
        super().__init__()
        self.student, self.teacher, self.true_state = student, teacher, bool(true_state)
        extra = [TRUE_OBSERVATION] if self.true_state else []
        self.in_keys = list(dict.fromkeys([*student.in_keys, *teacher.in_keys, *extra]))
        self.out_keys = list(dict.fromkeys([*student.out_keys, *teacher.out_keys, "teacher_action"]))
        self.teacher_rows: torch.Tensor | None = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.student(tensordict)
        student_action = tensordict.get("action")
        if self.true_state:  # the teacher sees the truth for this one call; the rollout keeps the sensors' view
            sensed = tensordict.get("observation")
            tensordict.set("observation", tensordict.get(TRUE_OBSERVATION))
        self.teacher(tensordict)  # overwrites "action"; its state follows the applied action via "prev_action"
        if self.true_state:
            tensordict.set("observation", sensed)
        teacher_action = tensordict.get("action")
        tensordict.set("teacher_action", teacher_action)
        rows = self.teacher_rows
        if rows is not None:
            rows = rows.reshape(-1, *([1] * (teacher_action.ndim - 1)))
            tensordict.set("action", torch.where(rows, teacher_action, student_action))
        return tensordict


def warm_record(cfg: DictConfig, result: WarmStartResult, learners: int = 1) -> dict:
    """The checkpoint's "warm_start" record of one learner's DAgger warm start. "seconds" is the process's
    wall-clock, shared by the `learners` cloned in it (train.learners=K)."""
    t = cfg.train
    return {"teacher": str(t.warm_start), "frames": result.frames, "rounds": result.rounds,
            "polish_epochs": int(t.warm_start_polish_epochs), "seconds": result.seconds, "learners": int(learners),
            "history": result.history}


def set_log_std(actor, log_std: float) -> None:
    """Set the state-independent log std (thrust-limit units) of a learned actor (or of a population's K actors)."""
    # AddStateIndependentNormalScale, or population.StackedNormalScale (K of them, the same parameter name)
    heads = [m for m in actor.modules() if isinstance(m, AddStateIndependentNormalScale)
             or isinstance(getattr(m, "state_independent_scale", None), torch.nn.Parameter)]
    if not heads:
        raise ValueError("the actor has no state-independent std to set (AddStateIndependentNormalScale)")
    with torch.no_grad():
        for head in heads:
            head.state_independent_scale.fill_(float(log_std))


def cloning_errors(actor, batch: TensorDictBase, u_max: torch.Tensor) -> torch.Tensor:
    """The squared error, in thrust-limit units, between the actor's deterministic action and "teacher_action" at
    every [envs, time, axis] of `batch` (recurrent mode: the GRUs run over each whole sequence from its first step)."""
    with set_recurrent_mode(True):
        dist = actor.get_dist(batch.select(*actor.in_keys, strict=False).copy())
    mean = dist.deterministic_sample
    return ((mean - batch["teacher_action"]) / u_max).pow(2)


def cloning_loss(actor, batch: TensorDictBase, u_max: torch.Tensor) -> torch.Tensor:
    """The mean of `cloning_errors` over [envs, time] sequences."""
    return cloning_errors(actor, batch, u_max).mean()


def cloning_step(actor, optimizer: torch.optim.Optimizer, batch: TensorDictBase, u_max: torch.Tensor,
                 max_grad_norm: float, stage: str = "step") -> float:
    """One gradient step of `cloning_loss` on `batch` (gradient norm clipped); the loss. A non-finite loss raises
    before any update, naming `stage`."""
    loss = cloning_loss(actor, batch, u_max)
    if not torch.isfinite(loss):
        raise FloatingPointError(f"non-finite behaviour-cloning loss in warm-start {stage}")
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(actor.parameters(), max_grad_norm)
    optimizer.step()
    return loss.item()


# How often the DAgger state is saved for a continuation (a round takes 10-90 s; the state grows by about 1 MB
# per round and learner at 64 environments, 60 MB for DOB-Net's 60 rounds: not rewritten after every round)
PROGRESS_EVERY_S = 600.0

# Inputs of the learned actors that are observations (everything else they read is a recurrent state)
_INPUT_KEYS = ("observation", "prev_action", "observation_history", "prev_action_history", "is_init")


def _median_distance(data: TensorDictBase) -> float:
    """Median over episodes of the per-episode median distance over steps 101-200 (the comparison's metric)."""
    distance = data["next", "observation"][..., :3].norm(dim=-1)
    late = distance[:, 100:] if distance.shape[1] > 100 else distance
    return float(late.median(-1).values.median())


def warm_start(cfg: DictConfig, actor, make_env: Callable[..., object],
               stop: Callable[[], bool] = lambda: False, say: Callable[[str], None] = print,
               progress: Path | None = None, log: ScalarLog | None = None) -> WarmStartResult:
    """DAgger from the teacher `cfg.train.warm_start` into `actor` (in place): see the module docstring.

    `make_env(num_envs=..., seed=...)` builds the method's training env; the warm start uses its own env (seed
    cfg.seed + 1_000_003), so the RL phase after it draws the same episodes as a run without a warm start.
    `stop()` is polled at every step (a signal): the rounds done so far are kept. `progress`: the file the
    DAgger state is saved to (see `dagger`), from which a second call continues; `log`: see `dagger`."""
    # Adam on the actor only, its own state: the RL optimizer starts fresh after the warm start.
    optimizer = torch.optim.Adam(actor.parameters(), lr=float(cfg.train.warm_start_lr))
    max_norm = float(cfg.train.warm_start_max_grad_norm)

    def step(batch: TensorDictBase, u_max: torch.Tensor, stage: str) -> list[float]:
        return [cloning_step(actor, optimizer, batch, u_max, max_norm, stage)]

    return dagger(cfg, actor, FastPolicy(actor), optimizer, step, [int(cfg.seed)], make_env, stop, say,
                  progress, log=log)[0]


def dagger(cfg: DictConfig, actor, student: TensorDictModuleBase, optimizer: torch.optim.Optimizer,
           step: Callable[[TensorDictBase, torch.Tensor, str], list[float]], seeds: list[int],
           make_env: Callable[..., object], stop: Callable[[], bool] = lambda: False,
           say: Callable[[str], None] = print, progress: Path | None = None,
           progress_every_s: float = PROGRESS_EVERY_S, log: ScalarLog | None = None) -> list[WarmStartResult]:
    """The DAgger rounds and the polish for K = len(seeds) learners at once (K = 1: `warm_start`; K > 1: a
    population, dobnet_trl/training/population.py, whose env rows k*N .. (k+1)*N - 1 and batch rows are learner k's).

    `student` acts in the rollouts (FastPolicy, or the population's policy); `step(batch, u_max, stage)` takes one
    gradient step of `optimizer` on a [K * minibatch, T] batch (learner k's episodes in its k-th block) and returns
    the K learners' losses. Each learner draws its teacher rows and minibatch order from its own generator (seed +
    1_000_003) and fits only its own episodes; the env (seed cfg.seed + 1_000_003) and the teacher are shared.

    `progress`: every `progress_every_s` seconds and when `stop()` says so, at a round's or polish epoch's end,
    the whole DAgger state (weights, Adam, every round's episodes, the generators', env's and torch's RNG) is
    written there; if the file exists at the start, the warm start continues from it, and ends as the
    uninterrupted one would (tests/test_warm_start.py). A file of another config is refused. `stop()` is polled
    at every rollout step and gradient step: a stop inside a round (or polish epoch) saves the state at its start,
    so the answer comes within a step, and the continuation redoes that round as the uninterrupted run did.

    `log(k, name, value, step)`: learner k's per-round scalars (cloning_loss, student_distance_101_200,
    teacher_distance_101_200, teacher_share) and per-epoch polish_loss, at step = its DAgger frames so far.
    cfg.train.progress_bar: a bar over the rounds and polish epochs with an ETA."""
    t = cfg.train
    rounds = int(t.warm_start_rounds)
    epochs = int(t.warm_start_epochs)
    minibatch = int(t.warm_start_minibatch_envs)
    fraction, decay = float(t.warm_start_teacher_fraction), float(t.warm_start_teacher_fraction_decay)
    polish = int(t.get("warm_start_polish_epochs", 0))
    if polish < 0:
        raise ValueError(f"train.warm_start_polish_epochs must be >= 0, got {polish}")
    if rounds < 1 or epochs < 1 or minibatch < 1:
        raise ValueError("train.warm_start_rounds, _epochs and _minibatch_envs must be >= 1, got "
                         f"{rounds}, {epochs}, {minibatch}")
    if not (0.0 <= fraction <= 1.0 and 0.0 <= decay <= 1.0):
        raise ValueError(f"train.warm_start_teacher_fraction and _decay must lie in [0, 1], got {fraction}, {decay}")
    k_count = len(seeds)
    sizes = {"num_envs": k_count * int(cfg.env.num_envs)} if k_count > 1 else {}
    env = make_env(seed=int(cfg.seed) + 1_000_003, **sizes)
    teacher = make_teacher(str(t.warm_start), cfg, env)
    env.append_transform(get_primers_from_module(teacher))
    num_envs, steps = env.batch_size[0] // k_count, int(cfg.env.max_steps)
    u_max = env.action_spec.space.high.reshape(-1, 3)[0].to(torch.float32)
    set_log_std(actor, float(t.warm_start_log_std))
    mix = TeacherMix(student, teacher, teacher_reads_true_state(cfg, env))
    hidden = [k for k in actor.in_keys if k not in _INPUT_KEYS]  # GRU states: zero at every sequence start
    keep = [k for k in actor.in_keys if k not in hidden] + ["teacher_action", ("next", "observation")]
    generators = [torch.Generator().manual_seed(int(s) + 1_000_003) for s in seeds]
    results, dataset = [WarmStartResult() for _ in seeds], []
    hidden_shapes: dict = {}

    def fit(pool: TensorDictBase, stage: str, lr_at: Callable[[float], float] | None = None) -> list[float]:
        """One pass over `pool` ([K, episodes, T]: each learner its own) in random whole-episode minibatches;
        each learner's mean loss. `lr_at(progress in [0, 1))` sets the learning rate per step (the polish's
        anneal); `stage` names the pass in an error."""
        losses = []
        chunks = [torch.randperm(pool.shape[1], generator=g).split(minibatch) for g in generators]
        for i in range(len(chunks[0])):
            if lr_at is not None:
                for group in optimizer.param_groups:
                    group["lr"] = lr_at(i / len(chunks[0]))
            batch = (pool[0][chunks[0][i]] if k_count == 1 else
                     torch.cat([pool[k][chunks[k][i]] for k in range(k_count)], 0))
            for key, shape in hidden_shapes.items():
                batch.set(key, torch.zeros(*batch.shape, *shape))
            check_stop()
            losses.append(step(batch, u_max, stage))
        return [sum(loss[k] for loss in losses) / len(losses) for k in range(k_count)]

    def pooled() -> TensorDictBase:  # every round's episodes so far, [K, rounds x N, T]: learner k's in row k
        return torch.cat([d.reshape(k_count, num_envs, *d.shape[1:]) for d in dataset], 1)

    def listed(values: list[float], fmt: str) -> str:  # the K learners' values, "a, b, c"
        return ", ".join(format(v, fmt) for v in values)

    signature = {"method": str(cfg.method.name), "seeds": [int(x) for x in seeds], "seed": int(cfg.seed),
                 "num_envs": num_envs, "steps": steps,
                 "warm_start": {k: (str(v) if k == "warm_start" else v) for k, v in t.items()
                                if str(k).startswith("warm_start") and k not in ("warm_start_from",
                                                                                 "warm_start_critic_updates")},
                 # the episodes' vehicle and disturbances, and the student itself: a continuation under another
                 # disturbance= or env.u_max= once mixed both configs' episodes in one clone (issue 30, item 4)
                 "env": OmegaConf.to_container(cfg.env, resolve=True),
                 "disturbance": OmegaConf.to_container(cfg.disturbance, resolve=True),
                 "disturbance_bias": float(t.get("disturbance_bias", 0.0) or 0.0),
                 "method_cfg": OmegaConf.to_container(cfg.method, resolve=True)}
    run_config = OmegaConf.to_container(cfg, resolve=True)  # what `train.resume=<run dir>` continues with
    first_round, first_epoch, elapsed = 0, 0, 0.0
    if progress is not None and Path(progress).is_file():
        state = load_checkpoint(progress)
        if state.get("signature") != signature:
            saved, now = flatten(state.get("signature") or {}), flatten(signature)
            differ = [f"{k}: {_short(saved.get(k))} there, {_short(now.get(k))} now"
                      for k in sorted(now.keys() | saved.keys()) if saved.get(k) != now.get(k)]
            raise TrainingError(f"{progress} holds the DAgger progress of another configuration ({'; '.join(differ)})"
                                ": continue it with that configuration, or move the file away to start afresh")
        actor.load_state_dict(state["actor"])
        optimizer.load_state_dict(state["optimizer"])
        for g, g_state in zip(generators, state["generators"]):
            g.set_state(g_state)
        env.base_env.set_rng_state(state["env_rng"])
        torch.set_rng_state(state["torch_rng"])
        dataset = [TensorDict(d, batch_size=[k_count * num_envs, steps]) for d in state["dataset"]]
        hidden_shapes = {k: torch.Size(v) for k, v in state["hidden_shapes"].items()}
        for result, saved in zip(results, state["results"]):
            result.frames, result.rounds, result.history = saved["frames"], saved["rounds"], saved["history"]
        first_round = state["rounds_done"]
        first_epoch = state["polish_done"]
        elapsed = float(state["elapsed"])
        if dataset:
            pool = pooled()
        say(f"warm start: continuing from {progress} after {first_round} rounds and {first_epoch} polish epochs")

    start = time.perf_counter() - elapsed
    saved_at = time.perf_counter()

    def check_stop(*_) -> None:  # also the rollout's per-step callback
        if stop():
            raise _Stopped

    def snapshot(rounds_done: int, polish_done: int) -> dict:
        """The whole DAgger state now, as copies (the weights and Adam's moments change in place)."""
        return {"signature": signature, "cfg": run_config, "rounds_done": rounds_done, "polish_done": polish_done,
                "actor": {k: v.clone() for k, v in actor.state_dict().items()},
                "optimizer": copy.deepcopy(optimizer.state_dict()),
                "generators": [g.get_state() for g in generators], "env_rng": env.base_env.get_rng_state().clone(),
                "torch_rng": torch.get_rng_state(), "dataset": [d.to_dict() for d in dataset],
                "hidden_shapes": {k: list(v) for k, v in hidden_shapes.items()},
                "results": [asdict(r) for r in results], "elapsed": time.perf_counter() - start}

    def save_progress(state: dict, force: bool = False) -> None:
        nonlocal saved_at
        if progress is None or not (force or time.perf_counter() - saved_at >= progress_every_s):
            return
        save_checkpoint(Path(progress), state)
        saved_at = time.perf_counter()
        say(f"warm start progress saved to {progress} ({state['rounds_done']} rounds, {state['polish_done']} "
            "polish epochs)")

    def stopped_at(state: dict) -> list[WarmStartResult]:
        """A stop inside a round or epoch: save the state at its start and report the rounds done by then."""
        save_progress(state, force=True)
        for result, saved in zip(results, state["results"]):
            result.frames, result.rounds, result.history = saved["frames"], saved["rounds"], saved["history"]
        return finish()

    def finish() -> list[WarmStartResult]:
        bar.close()
        for result in results:  # one process's wall-clock, shared by its K learners
            result.seconds = time.perf_counter() - start
        return results

    def one_round(r: int) -> tuple[TensorDictBase, list[float]]:
        """Round r: the episodes (teacher and student rows), then `epochs` passes over every round's data."""
        nonlocal hidden_shapes
        share = fraction * decay ** r
        mix.teacher_rows = torch.cat([torch.rand(num_envs, generator=g) < share for g in generators])
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            data = env.rollout(steps, mix, callback=check_stop, break_when_any_done=False)
        hidden_shapes = {k: data[k].shape[2:] for k in hidden}
        dataset.append(data.select(*keep, strict=False).clone())
        pool = pooled()
        for _ in range(epochs):
            losses = fit(pool, f"round {r + 1}")  # the last epoch's means are reported
        return data, losses

    def report_round(r: int, data: TensorDictBase, losses: list[float]) -> None:
        share = fraction * decay ** r
        taught = []
        for k, result in enumerate(results):
            rows = slice(k * num_envs, (k + 1) * num_envs)  # learner k's envs
            own, teacher_rows = data[rows], mix.teacher_rows[rows]
            taught.append(int(teacher_rows.sum()))
            result.frames += own.numel()
            result.rounds = r + 1
            record = {
                "round": r + 1, "frames": result.frames, "teacher_share": round(share, 4), "loss": losses[k],
                "student_distance_101_200": (_median_distance(own[~teacher_rows]) if bool((~teacher_rows).any())
                                             else math.nan),
                "teacher_distance_101_200": (_median_distance(own[teacher_rows]) if bool(teacher_rows.any())
                                             else math.nan)}
            result.history.append(record)
            if log is not None:
                log(k, "cloning_loss", losses[k], result.frames)
                log(k, "teacher_share", share, result.frames)
                for name in ("student_distance_101_200", "teacher_distance_101_200"):
                    if not math.isnan(record[name]):  # no student (or no teacher) rows this round
                        log(k, name, record[name], result.frames)
        student = [res.history[-1]["student_distance_101_200"] for res in results]
        # round 1 may have the teacher on every row: no student distance yet, said in words rather than "nan"
        told = (f"student median distance 101-200 {listed(student, '.3f')} m" if not all(map(math.isnan, student))
                else "no student rows yet")
        say(f"warm start round {r + 1}/{rounds}: teacher on {', '.join(map(str, taught))}/{num_envs} envs, "
            f"cloning loss {listed(losses, '.4f')}, {told} "
            f"({results[0].frames:,} frames{' per learner' if k_count > 1 else ''}, "
            f"{time.perf_counter() - start:.0f} s)")
        bar.set_postfix_str(f"round {r + 1}/{rounds}, loss {listed(losses, '.4f')}", refresh=False)
        bar.update()

    from tqdm import tqdm

    bar = tqdm(total=rounds + polish, initial=first_round + first_epoch, desc="warm start", unit="stage",
               dynamic_ncols=True, disable=not bool(t.get("progress_bar", False)), smoothing=0.3)
    for r in range(first_round, rounds):
        at_start = snapshot(r, 0)
        try:
            data, losses = one_round(r)
        except _Stopped:
            return stopped_at(at_start)
        report_round(r, data, losses)
        save_progress(snapshot(r + 1, 0), force=stop())
        if stop():
            return finish()
    if polish > 0:  # on the last round's pool: every round's data, no new episodes
        lr0 = float(t.warm_start_lr)
        pool = pooled()
        for e in range(first_epoch, polish):
            at_start = snapshot(rounds, e)
            try:
                losses = fit(pool, f"polish epoch {e + 1}", lambda progress: lr0 * (1.0 - (e + progress) / polish))
            except _Stopped:
                return stopped_at(at_start)
            for k, result in enumerate(results):
                result.history.append({"polish_epoch": e + 1, "loss": losses[k]})
                if log is not None:
                    log(k, "polish_loss", losses[k], result.frames)
            say(f"warm start polish epoch {e + 1}/{polish}: cloning loss {listed(losses, '.4f')} over {pool.shape[1]} "
                f"episodes{' per learner' if k_count > 1 else ''} ({time.perf_counter() - start:.0f} s)")
            bar.set_postfix_str(f"polish loss {listed(losses, '.4f')}", refresh=False)
            bar.update()
            save_progress(snapshot(rounds, e + 1), force=stop())
            if stop():
                return finish()
    return finish()


class _Stopped(Exception):
    """A stop signal inside a DAgger round or polish epoch (dagger's check_stop)."""
