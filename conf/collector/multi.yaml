# TorchRL MultiSyncCollector: worker processes, each with its own batched environment (expensive envs).
name: multi
num_workers: 2
