# TorchRL MultiSyncCollector: worker processes, each with its own batched environment (num_envs / num_workers
# vehicles, its own seed), for expensive environments. Here 2x slower than `single` (dobnet_n64: 1.6 k frames/s
# at 16 envs, 18.8 k at 256, 2 workers) and ~10 s to spawn. Resume continues with fresh worker seeds (not exact).
name: multi
num_workers: 2
