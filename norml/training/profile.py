"""Where a meta-iteration's time goes: its phases compiled and timed one by one.

The training iteration is one fused program, so its phases cannot be timed inside it. At a
profiling iteration `MetaLearner.iteration` itself runs on the current state with a phase
runner that compiles each phase (`sample_train`, `adapt_tasks_with_vjp`, `sample_test`,
`outer_update`) as a program of its own and times it; the result is discarded. The seconds are
an estimate of the split (their sum is usually a little above the fused iteration's).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import jax

from norml.learner import MetaLearner, TrainState

# the phases of MetaLearner.iteration behind each reported time
PHASE_TIMES = {
    "time_sampling": ("sample_train", "sample_test"),
    "time_adaptation": ("adapt_tasks_with_vjp",),
    "time_outer_update": ("outer_update",),
}


def timed_phase_runner(compiled: dict[str, Callable], seconds: dict[str, float]) -> Callable:
    """A PhaseRunner (`run(name, phase, *args)`) that calls each phase as its own jitted program,
    kept in `compiled` by name, and records in `seconds[name]` the time of a call after a
    warm-up (the first call compiles)."""

    def run(name: str, phase: Callable, *args):
        if name not in compiled:
            compiled[name] = jax.jit(phase)
        jax.block_until_ready(compiled[name](*args))  # compile (first time) and warm up
        start = time.perf_counter()
        out = jax.block_until_ready(compiled[name](*args))
        seconds[name] = time.perf_counter() - start
        return out

    return run


def make_profiler(learner: MetaLearner) -> Callable[[TrainState], dict[str, float]]:
    """`profile(state)` for a state without a seed axis: the seconds of one iteration's phases
    on it, as {"time_sampling", "time_adaptation", "time_outer_update"}; each phase compiles
    once, at the first profile."""
    compiled: dict[str, Callable] = {}

    def profile(state: TrainState) -> dict[str, float]:
        seconds: dict[str, float] = {}
        learner.iteration(state, run=timed_phase_runner(compiled, seconds))
        return {key: sum(seconds[name] for name in phases) for key, phases in PHASE_TIMES.items()}

    return profile
