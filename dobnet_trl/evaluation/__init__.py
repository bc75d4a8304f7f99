"""From policies to numbers and pictures: evaluate (one method on seeded realisations -> metrics JSON), compare (all
methods, one table and the figures), replay and render (an episode as an animation), plotting (the figures),
runs (training run folders read back) and reproduction (the paper's claims from result JSONs). The command lines
are dobnet_trl/evaluate.py, compare.py, replay.py and plotting.py."""
