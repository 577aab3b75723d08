"""The meta-learner: inner (adaptation) step, outer PPO step, one meta-iteration."""

from norml.learner.meta_learner import MetaLearner
from norml.learner.state import HYPERPARAMETERS, TrainState

__all__ = ["HYPERPARAMETERS", "MetaLearner", "TrainState"]
