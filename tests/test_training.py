"""The compiled training loop: learning, determinism, chunking."""

import numpy as np
import pytest

from norml.presets import resolve_config
from norml.training import train

TIMING_KEYS = {"wall_time"}


def strip_timing(metrics):
    return [{k: v for k, v in m.items() if k not in TIMING_KEYS} for m in metrics]


def test_norml_learns_point_shaped_within_a_few_dozen_iterations():
    result = train(resolve_config("point-shaped", "norml", overrides={"iterations": 80, "lr_schedule": "constant"}))
    post = np.array([m["post_return"] for m in result.metrics])
    first, last = post[:10].mean(), post[-10:].mean()
    # from about -15 (random policy) to clearly better; the full run reaches about -0.2
    assert last > first + 5.0, (first, last)
    assert last > -9.0


def small(algo="norml", **overrides):
    base = dict(iterations=7, num_tasks=4, rollouts_per_task=5)
    base.update(overrides)
    return resolve_config("point-shaped", algo, overrides=base)


def test_same_seed_gives_identical_metrics_and_chunking_does_not_matter():
    a = train(small(iterations_per_call=10))
    b = train(small(iterations_per_call=3))  # chunks of 3, 3 and a last one of 1
    assert strip_timing(a.metrics) == strip_timing(b.metrics)
    c = train(small(seed=1))
    assert [m["post_return"] for m in c.metrics] != [m["post_return"] for m in a.metrics]


def test_metrics_rows_hold_the_documented_fields():
    result = train(small(iterations=3))
    assert [m["iteration"] for m in result.metrics] == [1, 2, 3]
    for key in ("pre_return", "post_return", "env_steps", "wall_time", "outer_loss", "grad_norm", "offset_norm"):
        assert key in result.metrics[0]
    steps = [m["env_steps"] for m in result.metrics]
    assert steps == [4 * 5 * 10 * 2 * i for i in (1, 2, 3)]  # shaped: no early ends, cumulative


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["maml", "maml-offset", "maml-laf", "dr"])
def test_reward_based_and_ablation_presets_improve_point_shaped(algo):
    result = train(resolve_config("point-shaped", algo, overrides={"iterations": 150}))
    post = np.array([m["post_return"] for m in result.metrics])
    assert post[-20:].mean() > post[:20].mean() + 1.0
