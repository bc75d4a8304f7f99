"""The full reproduction (scripts/reproduce.py, issue 16), one job per module:

- common: the recipes, methods, scenarios, seeds and the output paths (PATHS), the plan's records;
- plan: which method x scenario x seed runs are done, partial or missing, and the training tasks that complete them;
- estimate: the time those tasks take (the benches, the PPO study, the finished clones);
- launch: the tasks as hydra multiruns of dobnet_trl.train (joblib here, submitit on a cluster): shared by
  scripts/study.py and scripts/rl_study.py;
- finals: the finished seeds verified, adopted from elsewhere, shipped to pretrained/;
- evaluation: every final on the comparison's realisations and under the constant push;
- report: the tables, figures, the README block and the claims page.

Nothing here imports torch at module level: `reproduce.py --dry-run` (plan + estimate) runs without it.
"""
