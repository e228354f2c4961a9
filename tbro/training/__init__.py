"""Domain-agnostic training protocols: ETO and end-to-end (NeuRO)."""

from tbro.training.trainers import E2ETrainer, ETOTrainer, TrainConfig, evaluate

__all__ = ["E2ETrainer", "ETOTrainer", "TrainConfig", "evaluate"]
