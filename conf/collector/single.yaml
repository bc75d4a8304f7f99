# TorchRL Collector: one process steps the whole batched environment. Default: fastest here for this cheap env
# (dobnet_n64, measured on 2 shared cores: 4.2 k frames/s at 16 envs, 36 k at 256, 37.5 k at 1024).
# Exact resume (train.resume) is supported with this collector.
name: single
num_workers: 1
