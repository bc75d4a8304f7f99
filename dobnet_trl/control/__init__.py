"""What acts on the vehicle: the policy of every method. classical (RISE, DOBC), predictive (the causal predictive
MPC), trajopt (the oracle), controllers (the non-learned methods from their config) and policies (any of the eleven
methods as a TorchRL policy, a learned one from its checkpoint)."""
