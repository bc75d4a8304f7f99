# TorchRL's wandb logger, offline: no network, no account; `wandb sync <run>/wandb/offline-run-*` uploads later.
backend: wandb
project: dobnet-trl
mode: offline
