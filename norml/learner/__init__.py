"""The meta-learner: inner (adaptation) step, outer PPO step, one meta-iteration."""

from norml.learner.meta_learner import MetaLearner, TrainState

__all__ = ["MetaLearner", "TrainState"]
