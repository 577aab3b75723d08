"""Training: the compiled loop, metrics, evaluation and checkpoints."""

from norml.training.train import TrainResult, train

__all__ = ["TrainResult", "train"]
