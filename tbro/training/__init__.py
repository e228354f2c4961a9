"""Domain-agnostic training protocols: ETO and end-to-end (NeuRO)."""

from tbro.training.trainers import (
    SELECT_Q,
    DecisionTask,
    E2ETrainer,
    ETOTrainer,
    TrainConfig,
    evaluate,
    validation_halves,
)

__all__ = [
    "SELECT_Q",
    "DecisionTask",
    "E2ETrainer",
    "ETOTrainer",
    "TrainConfig",
    "evaluate",
    "validation_halves",
]
