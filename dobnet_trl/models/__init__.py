"""The learned methods' networks: networks (the TorchRL actor and critic of each method), plain_actor (the same
actor as plain PyTorch over its own sub-modules) and export (that actor as a deployable controller step)."""
