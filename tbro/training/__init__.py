"""Domain-agnostic training protocols: ETO and end-to-end (NeuRO)."""

from tbro.training.trainers import DecisionTask, E2ETrainer, ETOTrainer, TrainConfig, evaluate

__all__ = ["DecisionTask", "E2ETrainer", "ETOTrainer", "TrainConfig", "evaluate"]
