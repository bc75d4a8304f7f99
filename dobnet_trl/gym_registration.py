"""Registers the single-vehicle gymnasium id on `import dobnet_trl`."""

GYM_ID = "dobnet_trl/AUVStationKeeping-v0"


def default_max_steps() -> int:
    """The episode length of conf/env/auv.yaml (read without composing hydra: this runs on every import)."""
    from omegaconf import OmegaConf

    from dobnet_trl.config import CONF_DIR

    return int(OmegaConf.load(CONF_DIR / "env" / "auv.yaml").max_steps)


def register() -> None:
    try:
        import gymnasium
    except ImportError:  # gymnasium is a dependency; stay importable without it
        return
    if GYM_ID not in gymnasium.registry:
        # max_episode_steps: what wrappers and libraries read (the env also truncates itself at env.max_steps)
        gymnasium.register(id=GYM_ID, entry_point="dobnet_trl.envs.gym_env:AUVStationKeepingEnv",
                           max_episode_steps=default_max_steps())
