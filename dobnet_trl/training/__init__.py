"""The training of the learned methods (`python -m dobnet_trl.train`), one concept per module.

loop (train: the one loop, for one learner or K stacked ones) drives a learner object (learner.Learner: the
ordinary actor / critic; population.Population: K learners stacked into one set of networks, stacked.py) through
update.rl_update (the A2C / PPO update, for K >= 1 learners); builders makes the loss, optimizer, collector and
logger; aids holds the training-only modules (return normalisation, disturbance read-out); run_folder and resume
prepare the run folder and a resume's config; checks refuses bad configs before any of it; warm_start is the
DAgger warm start from a teacher controller (train.warm_start=NAME) that runs before the RL.
"""
