"""Training: the compiled loop, metrics and run directories."""

from norml.training.train import TrainResult, train

__all__ = ["TrainResult", "train"]
