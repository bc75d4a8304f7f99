"""dobnet-trl: DOB-Net (Wang, Lu, Yan, Liu) and its baselines on a batched TorchRL AUV environment."""

__version__ = "0.1.0"

from dobnet_trl import gym_registration as _gym_registration  # noqa: E402  registers dobnet_trl/AUVStationKeeping-v0

_gym_registration.register()
