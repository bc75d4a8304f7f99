"""Registers the single-vehicle gymnasium id on `import dobnet_trl`."""

GYM_ID = "dobnet_trl/AUVStationKeeping-v0"


def register() -> None:
    try:
        import gymnasium
    except ImportError:  # gymnasium is a dependency; stay importable without it
        return
    if GYM_ID not in gymnasium.registry:
        gymnasium.register(id=GYM_ID, entry_point="dobnet_trl.envs.gym_env:AUVStationKeepingEnv")
