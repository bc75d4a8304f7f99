"""Benchmarks of dobnet-trl and their plain-PyTorch yardsticks; not installed with the package.

Run from the repository root: `python -m benchmarks.bench env|train|latency` (see benchmarks/bench.py) and
`python -m benchmarks.speed_ablation 16 256`.
"""
