"""PPO + GRU baseline agents for MultiON: NoMap, OracleMap, OracleEgoMap, OracleEgoMap+aux."""

from tbro_domains.navigation.agents.policy import AGENTS, NavPolicy, PolicyConfig, agent_spec
from tbro_domains.navigation.agents.ppo import (
    PolicyActor,
    PPOConfig,
    PPOTrainer,
    evaluate_policy,
    make_vector_env,
    rollout_frames,
    summarize,
)
from tbro_domains.navigation.agents.storage import RolloutStorage, compute_gae

__all__ = [
    "AGENTS",
    "NavPolicy",
    "PolicyActor",
    "PolicyConfig",
    "PPOConfig",
    "PPOTrainer",
    "RolloutStorage",
    "agent_spec",
    "compute_gae",
    "evaluate_policy",
    "make_vector_env",
    "rollout_frames",
    "summarize",
]
