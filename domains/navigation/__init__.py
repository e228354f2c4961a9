"""MultiON navigation domain. Importing it registers ``tbro/MultiON-v0`` with gymnasium
(when the optional ``navigation`` dependencies are installed)."""

ENV_ID = "tbro/MultiON-v0"


def register_envs() -> None:
    """Register the MultiON environment with gymnasium (idempotent)."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="tbro_domains.navigation.env.multion:MultiONEnv")


try:
    register_envs()
except ImportError:  # gymnasium / minigrid are the optional "navigation" extra
    pass
