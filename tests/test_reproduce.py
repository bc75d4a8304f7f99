"""scripts/reproduce.py and dobnet_trl/evaluation/reproduction.py: the dry run (plan + estimate, nothing written, no
torch), the seed tables, the selection by training return, refused options and the claims' verdict rule. Seconds."""

from __future__ import annotations

import importlib.util
import json
import math
import re
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

from dobnet_trl.evaluation import reproduction as R

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "scripts" / "reproduce.py"


class Reproduce:
    """scripts/reproduce.py (the CLI: parse_args, main) and dobnet_trl/reproduce/'s modules, as one namespace:
    a name is looked up in the script, then in each module (each name lives in one)."""

    def __init__(self, script):
        from dobnet_trl.reproduce import common, estimate, evaluation, finals, launch, plan, report

        self.modules = [script, plan, estimate, finals, evaluation, report, launch, common]
        self.common, self.report = common, report

    def __getattr__(self, name):
        for module in self.modules:
            if hasattr(module, name):
                return getattr(module, name)
        raise AttributeError(name)


@pytest.fixture(scope="module")
def rp():
    spec = importlib.util.spec_from_file_location("reproduce_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    yield Reproduce(module)
    sys.modules.pop(spec.name, None)


@pytest.fixture
def sandbox(rp, tmp_path, monkeypatch):
    """The reproduction writing into tmp_path (--output-root): runs/reproduce/, results/reproduce/, pretrained/,
    docs/reproduction.md, README.md."""
    monkeypatch.setattr(rp.PATHS, "root", tmp_path)
    return tmp_path


def _metrics(d_early: float, d_late: float, r: float = 0.3, ratio: float | None = 2.0, ret: float = -40.0) -> dict:
    return {"distance": {"steps_1_100": {"median": d_early}, "steps_101_200": {"median": d_late}},
            "converged_radius": {"median": r, "p95": 2 * r}, "return_mean": ret,
            "median_ratio_to_oracle": ratio}


def _snapshot(*folders: Path) -> dict[str, float]:
    return {str(p): p.stat().st_mtime_ns for f in folders if f.exists() for p in [f, *f.rglob("*")]}


@pytest.mark.heavy
def test_dry_run_prints_the_plan_and_estimate_writes_nothing_and_needs_no_torch():
    watched = [REPO / "runs", REPO / "results", REPO / "pretrained", REPO / "docs"]
    before = _snapshot(*watched)
    # a fourth seed: the committed reproduction holds seeds 0-2 of every group, so seed 3 is what a plan trains
    code = ("import sys, runpy; sys.argv = ['reproduce.py', '--dry-run', '--recipe', 'distill', '--jobs', '2', "
            "'--seeds', '0', '1', '2', '3']\n"
            "try:\n    runpy.run_path(%r, run_name='__main__')\n"
            "except SystemExit as e:\n    assert e.code == 0, e.code\n"
            "print('TORCH_IMPORTED', 'torch' in sys.modules)\n" % str(SCRIPT))
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    # the distillation recipe: the clone, no RL frames (RECIPE_FRAMES), and the DAgger stage in the estimate
    assert "14 method x scenario groups, 56 seed runs of 0 RL frames" in text
    # every seed not done yet (the committed seed files count as done) is one warm start to run
    states = re.findall(r"s\d (done|missing|partial|final)", text)
    assert len(states) == 56 and states.count("missing") >= 14
    assert f"DAgger stage: {states.count('missing')} warm start(s)" in text
    for method in ("a2c", "hwa2c_x", "hwa2c_xu", "ra2c_x", "ra2c_xu", "dobnet_n3", "dobnet_n64"):
        assert f"{method}-small [" in text and f"{method}-large [" in text
    assert "dobnet_trl.train" in text and "[reproduce] estimate:" in text
    assert "source: results/bench/train_cpu_1thread.json" in text and "s wall-clock" in text
    assert "TORCH_IMPORTED False" in text
    assert _snapshot(*watched) == before  # nothing created, changed or removed


def test_population_where_the_recipe_allows_it_else_one_process_per_seed(rp, sandbox):
    ppo = rp.plan(rp.parse_args(["--methods", "a2c", "--scenarios", "large", "--frames", "1000", "--recipe", "ppo"]))[0]
    assert [t.kind for t in ppo.tasks] == ["population"] and ppo.tasks[0].seeds == [0, 1, 2]
    assert "train.learners=3" in ppo.tasks[0].cmd and "train.learners_seeds=[0,1,2]" in ppo.tasks[0].cmd
    # distill and warm_mpc start with a DAgger warm start, which a population runs for all its learners
    for recipe, marker in (("distill", "preset=distill"), ("warm_mpc", "preset=warm_mpc")):
        warm = rp.plan(rp.parse_args(["--methods", "dobnet_n64", "--scenarios", "large", "--recipe", recipe]))[0]
        assert warm.population_refused == []
        assert [t.kind for t in warm.tasks] == ["population"] and marker in warm.tasks[0].cmd
        assert "train.learners_seeds=[0,1,2]" in warm.tasks[0].cmd
    # the default (pure-RL) recipe trains three seeds as one population too; the one-learner options do not
    dob = rp.plan(rp.parse_args(["--methods", "dobnet_n64", "--scenarios", "large"]))[0]
    assert dob.population_refused == [] and [t.kind for t in dob.tasks] == ["population"]


def test_interrupted_seed_is_resumed_finished_seed_skipped(rp, sandbox):
    args = rp.parse_args(["--methods", "a2c", "--scenarios", "small", "--frames", "5000"])
    from dobnet_trl.config import compose

    gdir = rp.group_dir(args, "a2c", "small", int(compose(["+method=a2c"]).env.num_envs))  # the recipe's env count
    pop = gdir / "pop-s0_1_2"
    for k, files in enumerate([["checkpoint_000000002000.pt", "final.pt"], ["checkpoint_000000002000.pt"], []]):
        (pop / f"learner_{k}").mkdir(parents=True)
        for name in files:
            (pop / f"learner_{k}" / name).write_bytes(b"x")
    (pop / "learner_0" / rp.MARKER).write_text(json.dumps({"frames": 5000, "reward": -1.0}))
    group = rp.plan(args)[0]
    assert [s.status for s in group.seeds] == ["done", "partial", "missing"]
    kinds = {t.kind: t for t in group.tasks}
    assert set(kinds) == {"resume", "single"}  # one missing seed: no population of one
    assert f"train.resume={pop / 'learner_1'}" in kinds["resume"].cmd and kinds["resume"].frames_left == 3000
    assert kinds["single"].seeds == [2]
    # as multirun jobs: the resume continues in its own folder, the new seed lands in <group>/s2
    jobs = {j.label.split()[0]: j for j in rp.launch_jobs([group])}
    assert jobs["resume"].overrides == {"+method": "a2c", "disturbance": "small",
                                        "train.resume": str(pop / "learner_1")}
    assert jobs["resume"].subdir == "${train.resume}" and jobs["single"].folder == gdir / "s2"
    assert jobs["single"].sweep_dir == gdir.parent and jobs["single"].subdir == "${method.name}-${disturbance.name}/s${seed}"


def test_an_interrupted_population_resumes_as_one_process(rp, sandbox):
    """All learners of pop-s0_1_2 stopped at one frame count: one resume of the population folder (as the
    population trained), not three processes; a learner at other frames sends the group back to one by one."""
    args = rp.parse_args(["--methods", "a2c", "--scenarios", "large", "--frames", "5000"])
    from dobnet_trl.config import compose

    gdir = rp.group_dir(args, "a2c", "large", int(compose(["+method=a2c"]).env.num_envs))
    pop = gdir / "pop-s0_1_2"
    for k in range(3):
        (pop / f"learner_{k}").mkdir(parents=True)
        (pop / f"learner_{k}" / "checkpoint_000000002000.pt").write_bytes(b"x")
    group = rp.plan(args)[0]
    assert [s.status for s in group.seeds] == ["partial"] * 3
    assert len(group.tasks) == 1
    task = group.tasks[0]
    assert task.kind == "resume" and task.seeds == [0, 1, 2] and task.frames_left == 3000
    assert f"train.resume={pop}" in task.cmd and not any(c.startswith("train.learners") for c in task.cmd)
    (job,) = rp.launch_jobs([group])
    assert job.overrides["train.resume"] == str(pop) and job.subdir == "${train.resume}"
    assert job.sweep_dir == gdir.parent
    # the estimate counts three learners' frames for the one process
    speeds = {"a2c": [(16, 1000.0), (64, 1000.0)]}
    assert rp.task_seconds(task, speeds, 1.0) == pytest.approx(3 * 3000 / 1000.0)
    # one learner further on (a kill during the three writes): each resumes from its own latest, one by one
    (pop / "learner_2" / "checkpoint_000000004000.pt").write_bytes(b"x")
    tasks = rp.plan(args)[0].tasks
    assert [(t.kind, t.seeds, t.frames_left) for t in tasks] == [("resume", [0], 3000), ("resume", [1], 3000),
                                                                  ("resume", [2], 1000)]
    # and --one-process-per-seed keeps them apart too
    (pop / "learner_2" / "checkpoint_000000004000.pt").unlink()
    apart = rp.plan(rp.parse_args(["--methods", "a2c", "--scenarios", "large", "--frames", "5000",
                                   "--one-process-per-seed"]))[0]
    assert [t.seeds for t in apart.tasks] == [[0], [1], [2]]


@pytest.mark.parametrize("argv", [["--methods", "rise"], ["--scenarios", "collected"], ["--jobs", "0"],
                                  ["--seeds", "1", "1"], ["--recipe", "nope"], ["--frames", "-5"],
                                  ["--dry-run", "--report-only"], ["--no-train", "--dry-run"],
                                  ["--adopt", "no-such.pt"]])
def test_bad_options_are_refused(rp, argv, capsys):
    with pytest.raises(SystemExit) as err:
        rp.parse_args(argv)
    assert err.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_seed_table_median_and_min_max(tmp_path):
    folder = tmp_path / "large"
    folder.mkdir()
    for seed, (d, ret) in enumerate([(0.30, -50.0), (0.10, -30.0), (0.20, -45.0)]):
        (folder / f"dobnet_n64-s{seed}.json").write_text(json.dumps(_metrics(0.5, d, ratio=d / 0.05, ret=ret)))
    (folder / "rise.json").write_text(json.dumps(_metrics(0.4, 0.175, ratio=3.9)))
    view = R.view_from_folders({"large": folder}, {}, ["dobnet_n64", "rise"], "test")
    table = R.seed_table(view["metrics"]["large"])
    row = next(line for line in table.splitlines() if line.startswith("| DOB-Net n=64"))
    assert "| 3 |" in row and "0.200 [0.100-0.300]" in row and "-45.0 [-50.0 to -30.0]" in row
    assert "400.0 [200.0-600.0]" in row  # the ratio to the oracle, in %
    rise = next(line for line in table.splitlines() if line.startswith("| RISE"))
    assert "| 1 |" in rise and "0.175 |" in rise and "[" not in rise
    assert R.spread([3.0, None, 1.0]) == (2.0, 1.0, 3.0) and R.spread([None]) is None


def test_selection_is_by_training_return_not_by_evaluation(rp, sandbox):
    tmp_path = sandbox
    # seed 0 evaluates best (smallest distance), seed 1 trained best (highest reward): seed 1 ships
    assert R.select_best({0: -60.0, 1: -30.0, 2: float("nan")}) == 1
    with pytest.raises(ValueError):
        R.select_best({0: None, 1: float("nan")})
    finals = {}
    for seed, reward in enumerate([-60.0, -30.0, -45.0]):
        ckpt = tmp_path / "runs" / f"s{seed}" / "final.pt"
        ckpt.parent.mkdir(parents=True)
        ckpt.write_bytes(f"seed {seed}".encode())
        finals.setdefault(("a2c", "large"), {})[seed] = {"seed": seed, "reward": reward, "frames": 10,
                                                         "recipe": "r", "checkpoint": str(ckpt)}
    args = rp.parse_args(["--methods", "a2c"])
    out_root = tmp_path / "results" / "t"
    assert rp.ship(finals, args, out_root) == []
    assert (tmp_path / "pretrained" / "a2c-large.pt").read_bytes() == b"seed 1"
    assert (tmp_path / "pretrained" / "seeds" / "a2c-large-s2-t.pt").read_bytes() == b"seed 2"
    assert json.loads((out_root / "training.json").read_text())["large"]["a2c"]["chosen_seed"] == 1
    # a shipped file that differs is kept without --replace-shipped, replaced with it
    (tmp_path / "pretrained" / "a2c-large.pt").write_bytes(b"older model")
    assert rp.ship(finals, args, out_root) == ["pretrained/a2c-large.pt"]
    assert (tmp_path / "pretrained" / "a2c-large.pt").read_bytes() == b"older model"
    rp.ship(finals, rp.parse_args(["--methods", "a2c", "--replace-shipped"]), out_root)
    assert (tmp_path / "pretrained" / "a2c-large.pt").read_bytes() == b"seed 1"


def test_clones_without_rl_are_chosen_by_their_cloning_loss():
    # no training return (no RL episodes): the lowest final cloning loss on the clone's own pool decides
    records = {0: {"reward": float("nan"), "clone_loss": 0.031}, 1: {"reward": None, "clone_loss": 0.029},
               2: {"reward": float("nan"), "clone_loss": 0.030}}
    assert R.select_seed(records) == (1, "final cloning loss (no RL frames)")
    # a finite training return wins over the loss, as select_best
    records[2]["reward"] = -40.0
    assert R.select_seed(records) == (2, "training reward_mean")
    with pytest.raises(ValueError):
        R.select_seed({0: {"reward": None, "clone_loss": None}})


def test_default_recipe_frames_follow_the_config_and_the_clone_cost_formula(rp):
    from dobnet_trl.config import compose

    # the default recipe trains what conf/config.yaml trains (pure RL, train.total_frames); distill: the clone
    assert rp.RECIPE_FRAMES["default"] == int(compose([]).train.total_frames) > 0
    assert rp.RECIPE_FRAMES["distill"] == int(compose(["preset=distill"]).train.total_frames) == 0
    assert rp.parse_args([]).frames == rp.RECIPE_FRAMES["default"]
    assert rp.parse_args(["--recipe", "distill"]).frames == 0 and rp.parse_args(["--recipe", "ppo"]).frames == rp.FRAMES
    with pytest.raises(SystemExit, match="--frames 0 trains nothing"):
        rp.plan(rp.parse_args(["--recipe", "ppo", "--frames", "0", "--methods", "a2c", "--scenarios", "large"]))
    # 2 rounds of 4 envs in minibatches of 2, 1 epoch each, 3 polish epochs: (2 + 4) + 3 x 4 = 18 steps
    speeds = {"a2c": {"rollout_s_per_round": 10.0, "num_envs": 8, "steps": 200, "cloning_step_s": 0.5,
                      "minibatch_envs": 2}}
    warm = {"rounds": 2, "epochs": 1, "minibatch_envs": 2, "polish_epochs": 3, "steps": 100}
    # rollout: 10 s x (4/8 envs) x (100/200 steps) = 2.5 s per round; a step: 0.5 s x (100/200) = 0.25 s
    assert rp.clone_seconds("a2c", 4, warm, speeds) == pytest.approx(2 * 2.5 + 18 * 0.25)
    assert R.recipe_signature({"train": {"warm_start": "predictive_mpc"}, "env": {"num_envs": 64}}, 0,
                              {"teacher": "predictive_mpc", "rounds": 60, "polish_epochs": 30}) == \
        "DAgger clone of predictive_mpc (60 rounds + 30 polish epochs) x 64 envs, no RL"
    # RL frames that fed only critic-only updates leave the actor the clone's; one more update changes it
    cfg = {"train": {"warm_start": "predictive_mpc", "warm_start_critic_updates": 200, "frames_per_env": 20,
                     "algorithm": "ppo"}, "env": {"num_envs": 64}}
    assert R.recipe_signature(cfg, 1280, {"teacher": "predictive_mpc", "rounds": 40, "polish_epochs": 30}) == \
        "DAgger clone of predictive_mpc (40 rounds + 30 polish epochs) x 64 envs, no RL"
    assert R.recipe_signature(cfg, 201 * 1280, None) == "PPO 0.257 M frames x 64 envs after a warm start"


def test_claim_verdict_rule():
    def view(n64: list[float], a2c: list[float], recipes: tuple[str, str]) -> dict:
        return {"metrics": {"large": {"dobnet_n64": [_metrics(0.5, d) for d in n64],
                                      "a2c": [_metrics(0.5, d) for d in a2c],
                                      "rise": [_metrics(0.4, 0.175)]}},
                "training": {"large": {"dobnet_n64": [{"recipe": recipes[0], "reward": -1.0}],
                                       "a2c": [{"recipe": recipes[1], "reward": -2.0}]}}}

    pairs = [("dobnet_n64", "a2c")]
    same = ("PPO 50 M", "PPO 50 M")
    assert R._pairs(view([0.1, 0.12], [0.3, 0.4], same), "large", pairs, R.d_late, True, 3).verdict == "reproduced"
    tie = R._pairs(view([0.1, 0.35], [0.3, 0.4], same), "large", pairs, R.d_late, True, 3)
    assert tie.verdict == "not reproduced" and "overlap" in tie.reason
    assert R._pairs(view([0.5], [0.3], same), "large", pairs, R.d_late, True, 3).verdict == "not reproduced"
    other = R._pairs(view([0.1], [0.3], ("PPO 5 M", "A2C 40 M")), "large", pairs, R.d_late, True, 3)
    assert other.verdict == "not comparable" and "budgets differ" in other.reason
    # against a classical controller the budgets do not matter
    rise = R._pairs(view([0.1], [0.3], ("PPO 5 M", "A2C 40 M")), "large", [("dobnet_n64", "rise")], R.d_late,
                    True, 3)
    assert rise.verdict == "reproduced"
    assert len(R.claims()) >= 20 and "| 1 | V.B |" in R.claims_markdown(
        {"metrics": {}, "training": {}, "single_seed": True})
    # a claim that rests on the paper's harder collected record says so where ours fails it
    milder = {"metrics": {"large": {"rise": [_metrics(0.36, 0.175, r=0.40)]},
                          "collected": {"rise": [_metrics(0.16, 0.006, r=0.013)]}}, "training": {}}
    row = next(line for line in R.claims_markdown(milder).splitlines() if "converged region grows" in line)
    assert "**not reproduced**" in row and R.COLLECTED_CAVEAT in row


def test_clones_without_rl_are_ranked_on_their_students_training_distance():
    # the DAgger history: 12 rounds (the first two taught by the teacher alone: no student distance), then polish
    history = [{"round": r, "student_distance_101_200": math.nan if r <= 2 else 0.1 * r} for r in range(1, 13)]
    history += [{"polish_epoch": 1, "loss": 0.01}]
    assert R.training_distance({"history": history}) == pytest.approx(0.1 * statistics.fmean(range(3, 13)))
    assert R.training_distance({"history": history}, last=2) == pytest.approx(1.15)
    assert R.training_distance(None) is None and R.training_distance({"history": history[:2]}) is None

    def view(xu: list[float], x: list[float], x_reward: float | None = None) -> dict:
        runs = {"hwa2c_xu": [{"recipe": "clone", "reward": math.nan, "training_distance": d} for d in xu],
                "hwa2c_x": [{"recipe": "clone", "reward": x_reward, "training_distance": d} for d in x]}
        return {"metrics": {}, "training": {"large": runs}}

    pairs = [("hwa2c_xu", "hwa2c_x")]
    better = R._pairs(view([0.20, 0.21], [0.26, 0.27]), "large", pairs, None, False, 1)  # lower distance wins
    assert better.verdict == "reproduced" and "DAgger" in better.measured and "0.205 [0.200-0.210] m" in better.measured
    worse = R._pairs(view([0.30, 0.31], [0.26, 0.27]), "large", pairs, None, False, 1)
    assert worse.verdict == "not reproduced" and "opposite" in worse.reason
    mixed = R._pairs(view([0.20], [0.26], x_reward=-40.0), "large", pairs, None, False, 1)  # a return vs a distance
    assert mixed.verdict == "not comparable"
    close = R._close_rewards(view([0.100, 0.101], [0.104]), "large", ("hwa2c_xu", "hwa2c_x"), 0.10)
    assert close.verdict == "reproduced" and "m" in close.measured


@pytest.mark.heavy  # ~5 s
def test_a_partial_reproduction_leaves_the_claims_page_on_the_shipped_models(rp, sandbox, monkeypatch):
    # results of one method and scenario only (as after `--methods a2c --scenarios small`): the page keeps
    # judging the shipped models, the subset's claims go beside its results
    (sandbox / "README.md").write_text("no tables\n")  # never the checkout's
    rp.PATHS.claims_doc.parent.mkdir(parents=True)
    rp.PATHS.claims_doc.write_text("# claims\n\nGenerated by `x` from the shipped models (...).\n")
    args = rp.parse_args(["--recipe", "distill", "--report-only"])
    out_root = rp.results_dir(args, rp.plan(rp.parse_args(["--recipe", "distill", "--methods", "a2c", "--scenarios", "small"])))
    out_root.mkdir(parents=True)
    (out_root / "training.json").write_text(json.dumps({"small": {"a2c": {"chosen_seed": 0, "seeds": []}}}))
    written = []
    report = rp.report  # the module: the functions report() calls are looked up there
    monkeypatch.setattr(report, "reproduction_view", lambda root: {"source": "subset", "training": {"small": {"a2c": []}}})
    monkeypatch.setattr(report, "shipped_view", lambda: {"source": "shipped"})
    monkeypatch.setattr(report, "tables_markdown", lambda view, out_root=None: "")
    monkeypatch.setattr(report, "figures", lambda view, root: [])
    monkeypatch.setattr(report, "write_claims_doc", lambda view, command, path=None:
                        written.append((view["source"], path or rp.PATHS.claims_doc)))
    report.report(args, rp.plan(args))
    assert written == [("subset", out_root / "claims.md"), ("shipped", rp.PATHS.claims_doc)]


def _checkpoint(path: Path, cfg: dict, frames: int, loss: float = 0.02) -> Path:
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"cfg": cfg, "frames": frames, "reward_mean": None,
                "warm_start": {"frames": 768_000, "history": [{"polish_epoch": 30, "loss": loss}]}}, path)
    return path


def _reproduction_cfg(method: str = "a2c", scenario: str = "small", seed: int = 0) -> dict:
    from omegaconf import OmegaConf

    from dobnet_trl.config import compose

    return OmegaConf.to_container(compose([f"+method={method}", f"disturbance={scenario}", "preset=distill", "logger=csv",
                                           "train.progress_bar=false", "train.total_frames=0", f"seed={seed}"]),
                                  resolve=True)


def test_a_fresh_clone_finds_the_committed_seed_files_instead_of_training_again(rp, sandbox):
    # runs/ is not in git: a seed shipped to pretrained/seeds/ by an earlier invocation is done on a fresh clone
    args = rp.parse_args(["--recipe", "distill", "--methods", "a2c", "--scenarios", "small"])
    gdir = rp.group_dir(args, "a2c", "small", 64)
    committed = rp.seed_file(gdir, 1)
    assert committed == sandbox / "pretrained" / "seeds" / "a2c-small-s1-distill-0M-64envs.pt"
    _checkpoint(committed, _reproduction_cfg(seed=1), 0)
    group = rp.plan(args)[0]
    assert [s.status for s in group.seeds] == ["missing", "done", "missing"]
    assert group.seeds[1].final == committed and [t.seeds for t in group.tasks] == [[0, 2]]  # one population
    finals = rp.verify_finals([group], args)
    assert list(finals[("a2c", "small")]) == [1] and finals[("a2c", "small")][1]["checkpoint"] == str(committed)
    # a run folder that is done takes precedence (it has the curves); the committed copy is the same file
    run = gdir / "s1"
    run.mkdir(parents=True)
    (run / "final.pt").write_bytes(committed.read_bytes())
    (run / rp.MARKER).write_text(json.dumps({"frames": 0, "reward": None}))
    assert rp.locate(gdir, 1, 0).final == run / "final.pt"


def test_a_subset_invocation_keeps_the_other_groups_training_record(rp, sandbox):
    out_root = sandbox / "results" / "distill-0M-64envs"
    out_root.mkdir(parents=True)
    earlier = {"small": {"hwa2c_x": {"chosen_seed": 0, "by": "x", "seeds": [{"seed": 0}]}}}
    (out_root / "training.json").write_text(json.dumps(earlier))
    ckpt = sandbox / "runs" / "s0" / "final.pt"
    ckpt.parent.mkdir(parents=True)
    ckpt.write_bytes(b"a2c seed 0")
    finals = {("a2c", "small"): {0: {"seed": 0, "reward": None, "clone_loss": 0.04, "frames": 0, "recipe": "r",
                                     "checkpoint": str(ckpt)}}}
    rp.ship(finals, rp.parse_args(["--recipe", "distill", "--methods", "a2c"]), out_root)
    record = json.loads((out_root / "training.json").read_text())
    assert record["small"]["hwa2c_x"] == earlier["small"]["hwa2c_x"]
    # the record names the committed seed file (loadable from a clone), not the run folder
    assert record["small"]["a2c"]["seeds"][0]["checkpoint"] == "pretrained/seeds/a2c-small-s0-distill-0M-64envs.pt"
    # a later `--seeds 1` adds seed 1 and keeps seed 0 (its committed file exists); the choice is over both
    ckpt1 = sandbox / "runs" / "s1" / "final.pt"
    ckpt1.parent.mkdir(parents=True)
    ckpt1.write_bytes(b"a2c seed 1")
    finals = {("a2c", "small"): {1: {"seed": 1, "reward": None, "clone_loss": 0.03, "frames": 0, "recipe": "r",
                                     "checkpoint": str(ckpt1)}}}
    rp.ship(finals, rp.parse_args(["--recipe", "distill", "--methods", "a2c", "--seeds", "1", "--replace-shipped"]), out_root)
    a2c = json.loads((out_root / "training.json").read_text())["small"]["a2c"]
    assert [r["seed"] for r in a2c["seeds"]] == [0, 1] and a2c["chosen_seed"] == 1  # the lower cloning loss
    assert (sandbox / "pretrained" / "a2c-small.pt").read_bytes() == b"a2c seed 1"


def test_adoption_takes_only_the_run_the_reproduction_would_train(rp, sandbox):
    cfg = _reproduction_cfg("a2c", "small", 2)
    assert rp.adoption_mismatches({"cfg": cfg, "frames": 1280}, cfg, 0) == []  # one critic-only update: the clone
    other = json.loads(json.dumps(cfg))
    other["train"]["warm_start_rounds"] = 40
    other["train"]["progress_bar"] = True  # display only: ignored
    reasons = rp.adoption_mismatches({"cfg": other, "frames": 0}, cfg, 0)
    assert reasons == ["train.warm_start_rounds: 40 (reproduction: 60)"]
    assert "no longer the clone's" in rp.adoption_mismatches({"cfg": cfg, "frames": 10_000_000}, cfg, 0)[0]
    # adopt: copied to the seed file, recorded, then found as done; a different existing seed file is never replaced
    src = _checkpoint(sandbox / "elsewhere" / "final.pt", cfg, 1280)
    bad = _checkpoint(sandbox / "elsewhere" / "r40.pt", other, 0)
    args = rp.parse_args(["--recipe", "distill", "--methods", "a2c", "--scenarios", "small"])
    with pytest.raises(SystemExit, match="warm_start_rounds: 40"):
        rp.adopt([src, bad], args)
    assert not (sandbox / "pretrained").exists()  # nothing adopted when any one is refused
    rp.adopt([src], args)
    dst = sandbox / "pretrained" / "seeds" / "a2c-small-s2-distill-0M-64envs.pt"
    assert dst.read_bytes() == src.read_bytes()
    adopted = json.loads((rp.PATHS.results / "distill-0M-64envs" / rp.ADOPTED).read_text())
    assert adopted == {"pretrained/seeds/a2c-small-s2-distill-0M-64envs.pt": {"from": "elsewhere/final.pt",
                                                                              "frames": 1280}}
    group = rp.plan(args)[0]
    assert group.seeds[2].status == "done"
    assert rp.verify_finals([group], args)[("a2c", "small")][2]["adopted_from"] == "elsewhere/final.pt"
    dst.write_bytes(b"another model")
    with pytest.raises(SystemExit, match="exists and differs"):
        rp.adopt([src], args)
    assert dst.read_bytes() == b"another model"


def test_the_estimate_is_calibrated_on_the_recipes_finished_clones(rp, sandbox):
    """training.json's recorded DAgger wall-clock calibrates the estimate: a method with finished clones costs its
    own median per missing seed, the others the bench's estimate times the median measured / bench ratio."""
    args = rp.parse_args(["--recipe", "distill", "--methods", "a2c", "ra2c_x", "--scenarios", "small", "large"])
    groups = rp.plan(args)
    out_root = rp.results_dir(args, groups)
    out_root.mkdir(parents=True)
    bench = rp.clone_seconds("a2c", 64, groups[0].warm_start, rp.clone_speeds())
    seeds = [{"seed": s, "dagger_seconds": 2.0 * bench + s} for s in (0, 1, 2)]
    (out_root / "training.json").write_text(json.dumps({"small": {"a2c": {"seeds": seeds}}}))
    assert rp.measured_clone_seconds(out_root) == {"a2c": [2.0 * bench, 2.0 * bench + 1, 2.0 * bench + 2]}
    lines = rp.estimate(groups, args)
    measured = next(line for line in lines if line.strip().startswith("measured:"))
    assert "3 finished clone(s)" in measured and "2.00x the bench's estimate" in measured
    # the 12 missing runs (no seed file in the sandbox) are 4 populations of 3 seeds, each 1.5 clones' time: 2 of
    # a2c at its own median, 2 of ra2c_x at the bench's estimate times a2c's measured / bench ratio
    assert rp.population_clone_factor(1) == 1.0 and rp.population_clone_factor(3) == 1.5
    ra2c = rp.clone_seconds("ra2c_x", 64, groups[0].warm_start, rp.clone_speeds())
    own = 2.0 * bench + 1
    expected = 2 * 1.5 * own + 2 * 1.5 * ra2c * own / bench
    assert f"{expected:,.0f} s for the missing ones" in measured
    assert "12 warm start(s) in 4 process(es)" in next(line for line in lines if "DAgger stage" in line)
    assert any(line.startswith("training calibrated on the finished clones") for line in lines)
    # a population's clones record their 1/K share of its wall-clock: one clone alone would take K / factor(K) x it
    seeds = [{"seed": s, "dagger_seconds": 500.0, "dagger_learners": 3} for s in (0, 1, 2)]
    (out_root / "training.json").write_text(json.dumps({"small": {"a2c": {"seeds": seeds}}}))
    assert rp.measured_clone_seconds(out_root) == {"a2c": [1000.0] * 3}


def test_the_compute_table_sums_the_recorded_wall_clock(rp):
    training = {"small": {"a2c": [{"seed": 0, "dagger_seconds": 1000.0}, {"seed": 1, "dagger_seconds": 1400.0},
                                  {"seed": 2}]},
                "large": {"dobnet_n64": [{"seed": 0, "dagger_seconds": 3600.0}]}}
    text = rp.compute_markdown(training)
    assert "| small | A2C | 2 | 1,200 [1,000-1,400] | 0.67 |" in text
    assert "| large | DOB-Net n=64 | 1 | 3,600 [3,600-3,600] | 1.00 |" in text
    assert "| all | | 3 | | 1.67 |" in text and "1 finished seed(s) carry no record" in text
    assert rp.compute_markdown({"small": {"a2c": [{"seed": 0}]}}) == ""


def test_the_push_table_reads_each_seeds_record(rp, tmp_path):
    folder = tmp_path / "evals" / "push"
    for name, error in (("classical/rise", 0.0005), ("large/a2c-s0", 0.018), ("large/a2c-s1", 0.019),
                        ("large/a2c-s2", 0.0185), ("large/dobnet_n64-s0", 0.0034)):
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / f"{name}.json").write_text(json.dumps({"steady_error_m": error}))
    training = {"large": {"a2c": [{"seed": 0}, {"seed": 1}, {"seed": 2}], "dobnet_n64": [{"seed": 0}, {"seed": 1}]}}
    text = rp.push_markdown(tmp_path, training)
    assert "| - | RISE | - | 0.05 |" in text
    assert "| large | A2C | 3 | 1.85 [1.80-1.90] |" in text
    assert "| large | DOB-Net n=64 | 1 | 0.34 [0.34-0.34] |" in text  # a seed without a record is left out
    assert rp.push_markdown(tmp_path / "none", training) == ""


def test_the_readme_table_is_rewritten_between_its_markers_only(rp, tmp_path):
    out_root = tmp_path / "out"
    push = out_root / "evals" / "push"
    (push / "large").mkdir(parents=True)
    (push / "classical").mkdir()
    for seed, error in ((0, 0.002), (1, 0.004)):
        (push / "large" / f"dobnet_n64-s{seed}.json").write_text(json.dumps({"steady_error_m": error}))
    (push / "classical" / "rise.json").write_text(json.dumps({"steady_error_m": 0.0005}))
    view = {"metrics": {"large": {"dobnet_n64": [_metrics(0.4, 0.12), _metrics(0.4, 0.10)],
                                  "rise": [_metrics(0.36, 0.175)], "trajopt": [_metrics(0.2, 0.045, ratio=None)]},
                        "small": {"dobnet_n64": [_metrics(0.1, 0.004), _metrics(0.1, 0.006)]}},
            "training": {"large": {"dobnet_n64": [{"seed": 0}, {"seed": 1}]}}}
    table = rp.readme_table(view, out_root)
    row = {line.split(" | ")[0]: line for line in table.splitlines()}
    # median [min-max] over seeds; the oracle has no ratio to itself; the push error in cm
    assert row["| DOB-Net n=64"] == ("| DOB-Net n=64 | 2 | 0.005 [0.004-0.006] | 0.110 [0.100-0.120] | - | "
                                      "0.300 [0.300-0.300] | -40.0 [-40.0 to -40.0] | 200 [200-200] | 0.30 [0.20-0.40] |")
    assert row["| RISE"].endswith("| 0.175 | - | 0.300 | -40.0 | 200 | 0.05 |")
    assert row["| Traj. opt."].endswith("| 0.045 | - | 0.300 | -40.0 | - | - |")
    readme = tmp_path / "README.md"
    first, last = rp.readme_markers(out_root.name)
    other_first, other_last = rp.readme_markers("other-0M-1envs")
    other = f"{other_first}\nanother reproduction's table\n{other_last}\n"
    readme.write_text(f"# title\n\nbefore\n{first}\nold table\n{last}\nafter\n{other}")
    assert rp.update_readme(view, out_root, readme)  # its own block only
    assert readme.read_text() == f"# title\n\nbefore\n{first}\n{table}\n{last}\nafter\n{other}"
    readme.write_text(f"no markers\n{other}")
    assert not rp.update_readme(view, out_root, readme) and readme.read_text() == f"no markers\n{other}"


@pytest.mark.parametrize("tag", ["default-50M-16envs", "distill-0M-64envs"])
def test_the_readmes_results_tables_are_the_committed_reproductions(rp, tag):
    # the README's numbers come from the script: each table is what that reproduction's committed results regenerate
    out_root = rp.PATHS.results / tag
    first, last = rp.readme_markers(tag)
    text = rp.PATHS.readme.read_text()
    assert text.count(first) == 1 and text.count(last) == 1
    block = text.split(first + "\n")[1].split(last)[0]
    assert block == rp.readme_table(rp.reproduction_view(out_root), out_root) + "\n"


def test_a_partial_report_keeps_a_full_reproductions_claims_page(rp, tmp_path):
    # the RL reproduction's partial reports must not replace the distilled reproduction's verdicts
    page = tmp_path / "reproduction.md"
    text = "# The paper's claims, one by one\n\nGenerated by `x` from this reproduction (results/reproduce/t).\n"
    page.write_text(text)
    assert not rp.claims_from_shipped_models(page)
    assert page.read_text() == text


@pytest.mark.heavy  # ~3 s of composes and realisation hashes
def test_evaluations_are_reused_and_a_record_without_its_arrays_is_kept(rp, sandbox, monkeypatch):
    """evaluate_finals evaluates each final and classical method once; a JSON whose .npz is gone (the arrays are
    not in git) gets its arrays back and keeps its bytes, unless the numbers moved beyond float32 noise."""
    import numpy as np

    from dobnet_trl.evaluation import evaluate as ev_module

    ckpt = sandbox / "final.pt"
    ckpt.write_bytes(b"checkpoint")
    sha = hashlib_sha(ckpt)
    value = {"d": 0.1234567}
    calls, shas = [], {}

    def fake_run_evaluation(cfg, quiet=False):
        out = Path(cfg.out)
        from dobnet_trl.evaluation.compare import realisation_sha256

        if cfg.disturbance.name not in shas:  # as evaluate records it (computed once: it generates 100 episodes)
            shas[cfg.disturbance.name] = realisation_sha256(cfg)
        record = {"method": cfg.method.name, "disturbance": cfg.disturbance.name, "episodes": 100, "seed": 1000,
                  "realisation_sha256": shas[cfg.disturbance.name],
                  "distance": {"steps_101_200": {"median": value["d"]}}}
        if cfg.get("checkpoint"):
            record["checkpoint_sha256"] = sha
        out.write_text(json.dumps(record))
        np.savez(out.with_suffix(".npz"), position=np.zeros((1, 2, 3)))
        calls.append(out.name)
        return record

    monkeypatch.setattr(ev_module, "run_evaluation", fake_run_evaluation)
    from dobnet_trl.reproduce import evaluation as reproduce_evaluation

    monkeypatch.setattr(reproduce_evaluation, "CLASSICAL", ["rise"])  # one classical method: each compose costs
    out_root = sandbox / "results" / "reproduce" / "t"
    finals = {("a2c", "small"): {0: {"checkpoint": str(ckpt)}}}
    rp.evaluate_finals(finals, out_root)
    assert sorted(calls) == ["a2c-s0.json", "rise.json"]
    record = out_root / "evals" / "small" / "a2c-s0.json"
    before = record.read_bytes()
    calls.clear()
    rp.evaluate_finals(finals, out_root)
    assert calls == []  # everything reused
    record.with_suffix(".npz").unlink()
    value["d"] = 0.1234567 + 1e-9  # float32 noise of a re-run
    rp.evaluate_finals(finals, out_root)
    assert len(calls) == 1 and record.read_bytes() == before and record.with_suffix(".npz").is_file()
    assert sorted(p.name for p in record.parent.iterdir()) == sorted(
        ["a2c-s0.json", "a2c-s0.npz", "classical"])  # no side file left
    record.with_suffix(".npz").unlink()
    value["d"] = 0.2  # a real change: the new record replaces the old
    rp.evaluate_finals(finals, out_root)
    assert json.loads(record.read_text())["distance"]["steps_101_200"]["median"] == 0.2
    assert sorted(p.name for p in record.parent.iterdir()) == sorted(["a2c-s0.json", "a2c-s0.npz", "classical"])


def hashlib_sha(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_report_figures_use_the_figure_module():
    # reproduce's figures once imported dobnet_trl.plotting (the command line since the package split) and crashed
    # at the end of a whole reproduction: the names figures() reads must be the figure module's
    import inspect

    from dobnet_trl.evaluation import plotting

    source = inspect.getsource(R_report().figures)
    used = set(re.findall(r"plotting\.(\w+)", source)) - {"py"}  # "plotting.py" in its docstring
    assert used >= {"LABELS", "run_curves", "distance_boxplot", "trajectories_3d"}
    assert all(hasattr(plotting, name) for name in used), sorted(n for n in used if not hasattr(plotting, n))


def R_report():
    from dobnet_trl.reproduce import report

    return report


@pytest.mark.heavy  # renders four figures (~5 s)
def test_the_report_draws_curves_boxplots_and_trajectories(sandbox):
    import numpy as np

    report = R_report()
    out_root = sandbox / "results" / "reproduce" / "t"
    (out_root / "curves").mkdir(parents=True)
    for seed in (0, 1):
        np.savetxt(out_root / "curves" / f"a2c-small-s{seed}.csv", np.c_[np.arange(1, 6) * 1000.0,
                                                                           -np.arange(50.0, 25.0, -5) - seed],
                   delimiter=",")
    (out_root / "training.json").write_text(json.dumps({"small": {"a2c": {"chosen_seed": 1}}}))
    rng = np.random.default_rng(0)
    evals = out_root / "evals" / "small"
    (evals / "classical").mkdir(parents=True)
    for name in ("a2c-s0", "a2c-s1", "classical/rise"):
        position = 0.1 * rng.standard_normal((4, 200, 3))
        np.savez(evals / f"{name}.npz", position=position, action=np.zeros((4, 200, 3)),
                 disturbance=np.zeros((4, 200, 3)), initial_position=position[:, 0], reward=np.zeros((4, 200)))
    made = report.figures({"metrics": {"small": {"a2c": {}, "rise": {}}}}, out_root)
    names = sorted(p.name for p in made)
    assert names == ["small_distance_boxplot.png", "small_trajectories_3d.png", "training_reward.png"]
    assert all((out_root / n).stat().st_size > 1000 for n in names)
