"""The meta-learner: inner (adaptation) step, outer PPO step, one meta-iteration."""

from norml.learner.meta_learner import MetaLearner
from norml.learner.spec import Hyperparams, LearnerSpec
from norml.learner.state import TrainState

__all__ = ["Hyperparams", "LearnerSpec", "MetaLearner", "TrainState"]
