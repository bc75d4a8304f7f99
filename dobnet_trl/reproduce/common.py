"""What a reproduction is made of: the recipes, methods, scenarios and seeds, where it reads and writes (PATHS),
and the plan's records (SeedState, Task, Group). No torch."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# The training recipe: hydra overrides on top of `+method=M disturbance=S`. "default" is the project's default config
# (conf/config.yaml, no extra overrides); the others are named alternatives (--recipe NAME). Edit here.
RECIPES: dict[str, list[str]] = {
    "default": [],                     # the project's default config (conf/config.yaml): the paper's A2C + stabiliser
    "distill": ["preset=distill"],     # DAgger clone of the predictive MPC, no RL frames (the default until the RL one)
    "ppo": ["preset=ppo"],             # PPO from scratch, the default before the warm start
    "warm_mpc": ["preset=warm_mpc"],   # DAgger from the predictive MPC, then gentle PPO (docs/guide/warm-start.md)
    "a2c": ["preset=a2c"],             # this project's A2C recipe before the recipe study
    "paper": ["preset=paper"],         # the paper's A2C at 16 agents
}

METHODS = ["a2c", "hwa2c_x", "hwa2c_xu", "ra2c_x", "ra2c_xu", "dobnet_n3", "dobnet_n64"]
SCENARIOS = ["small", "large"]
SEEDS = [0, 1, 2]
FRAMES = 50_000_000  # the paper: 16 agents x 43.4 h of 0.05 s steps
# RL frames per seed when --frames is not given: the paper's budget for the RL recipes (the default's is its
# conf/config.yaml train.total_frames; tests/test_reproduce.py ties the two); the distillation recipe is the DAgger
# clone with no RL after it (RL after the clone measured worse, docs/guide/warm-start.md).
RECIPE_FRAMES: dict[str, int] = {"default": FRAMES, "distill": 0, "ppo": FRAMES, "warm_mpc": FRAMES,
                                  "a2c": FRAMES, "paper": FRAMES}
EVALUATION = ["episodes=100", "seed=1000"]  # the comparison's realisations (docs/results.md)
ALSO_EVALUATED_ON = {"large": ["collected"]}  # large-trained models also face the measured records
CLASSICAL = ["rise", "dobc", "predictive_mpc", "trajopt"]
SHIPPED_CLAIMS_MARK = "from the shipped models"  # in the claims page's first paragraph when it judges those
# A reproduction's README table lies between these two lines (its tag: recipe-frames-envs); every report of that
# reproduction rewrites it, a partial one with the methods that are done (its seeds column says how many)
README_BEGIN = ("<!-- results table {tag}: written by `python scripts/reproduce.py` (results/reproduce/{tag}/), "
                "do not edit -->")
README_END = "<!-- end of the results table {tag} -->"
# the inputs: measured in this checkout, whatever the output root
BENCH = REPO / "results" / "bench" / "train_cpu_1thread.json"
CLONE_BENCH = REPO / "results" / "bench" / "clone_cpu_1thread.json"  # python -m benchmarks.bench clone --json ...
CONTROL_COST = REPO / "results" / "bench" / "control_cost.json"
STUDY_TABLE = REPO / "results" / "study" / "table.md"
# scripts/study.py's arm whose keys are preset=ppo's (the pure-RL PPO recipe): calibrates a PPO recipe's estimate
STUDY_DEFAULT_ARM = "ppo_privileged_stable"
MARKER = "reproduce_final.json"  # beside a verified final.pt: its frames and reward, so a dry run needs no torch
TRAIN_BASE = ["logger=csv", "train.progress_bar=false"]  # csv: dense curves without wandb


@dataclass
class Paths:
    """Where a reproduction writes (and finds its earlier output): the checkout by default, --output-root DIR
    puts runs/, results/, pretrained/, docs/reproduction.md and README.md under DIR instead. The committed
    evaluations of the classical methods and the oracle (results/<scenario>/) are read from the checkout."""
    root: Path = REPO

    @property
    def runs(self) -> Path:
        return self.root / "runs" / "reproduce"

    @property
    def results(self) -> Path:
        return self.root / "results" / "reproduce"

    @property
    def pretrained(self) -> Path:
        return self.root / "pretrained"

    @property
    def claims_doc(self) -> Path:
        return self.root / "docs" / "reproduction.md"

    @property
    def readme(self) -> Path:
        return self.root / "README.md"


PATHS = Paths()  # set by scripts/reproduce.py --output-root; tests point it at a tmp folder


def rel(path: Path) -> str:
    """A path as printed: relative to the output root (else the checkout) where it lies inside it."""
    for base in (PATHS.root, REPO):
        try:
            return str(Path(path).relative_to(base))
        except ValueError:
            pass
    return str(path)


@dataclass
class SeedState:
    seed: int
    folder: Path | None      # where its checkpoints are (None: nothing yet)
    status: str              # "done" (verified), "final" (final.pt, frames read at run time), "partial", "missing"
    frames: int = 0          # frames reached (done / partial)
    checkpoint: Path | None = None  # the final checkpoint when it is not folder/final.pt (a committed seed file)

    @property
    def final(self) -> Path | None:
        """The seed's final checkpoint: its run's final.pt, or the committed pretrained/seeds/ file."""
        if self.checkpoint is not None:
            return self.checkpoint
        return None if self.folder is None else self.folder / "final.pt"


@dataclass
class Task:
    kind: str                # "population", "single" or "resume"
    method: str
    scenario: str
    seeds: list[int]
    folder: Path
    frames_left: int         # per learner
    num_envs: int
    overrides: dict[str, str] = field(default_factory=dict)  # this task's own (launch.py sweeps them)
    cmd: list[str] = field(default_factory=list)  # the same as one plain (non-multirun) command, as printed


@dataclass
class Group:
    method: str
    scenario: str
    num_envs: int
    algorithm: str
    population_refused: list[str]   # the recipe options train.learners > 1 refuses (config.population_unsupported)
    seeds: list[SeedState]
    tasks: list[Task]
    warm_start: dict | None = None  # the recipe's DAgger stage (teacher, rounds, epochs, ...), or None


def tag(args: argparse.Namespace, num_envs: int) -> str:
    frames = f"{args.frames // 1_000_000}M" if args.frames % 1_000_000 == 0 else str(args.frames)
    return f"{args.recipe}-{frames}-{num_envs}envs"


def group_dir(args: argparse.Namespace, method: str, scenario: str, num_envs: int) -> Path:
    return PATHS.runs / tag(args, num_envs) / f"{method}-{scenario}"


def seed_file(group: Path, seed: int) -> Path:
    """The committed copy of a seed's final checkpoint (ship): pretrained/seeds/{method}-{scenario}-s{seed}-{tag}.pt,
    for the group folder runs/reproduce/{tag}/{method}-{scenario}."""
    return PATHS.pretrained / "seeds" / f"{group.name}-s{seed}-{group.parent.name}.pt"


def results_dir(args: argparse.Namespace, groups: list[Group]) -> Path:
    envs = sorted({g.num_envs for g in groups})
    return (PATHS.results / tag(args, envs[0]) if len(envs) == 1
            else PATHS.results / f"{tag(args, 0).rsplit('-', 1)[0]}-mixed")
