# One process steps the whole batched environment (fastest here for this cheap env: see README).
name: single
num_workers: 1
