"""MultiON navigation domain. Importing it registers ``tbro/MultiON-v0`` with gymnasium
(when the optional ``navigation`` dependencies are installed).

Without importing it first, name the module in the id, gymnasium 1.x's way of loading a
third-party env (it dropped the 0.x ``gymnasium.envs`` entry-point plugins, so an installed
package cannot register ids when only gymnasium is imported)::

    import gymnasium as gym
    env = gym.make("tbro_domains.navigation:tbro/MultiON-v0")   # imports and registers
    env = gym.make("tbro/MultiON-v0")                           # from then on, the short id
"""

ENV_ID = "tbro/MultiON-v0"
#: the id ``gym.make`` accepts in a process that has imported nothing but gymnasium
MAKE_ID = f"tbro_domains.navigation:{ENV_ID}"


def register_envs() -> None:
    """Register the MultiON environment with gymnasium (idempotent)."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="tbro_domains.navigation.env.multion:MultiONEnv")


try:
    register_envs()
except ImportError:  # gymnasium / minigrid are the optional "navigation" extra
    pass
