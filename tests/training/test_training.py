"""The compiled training loop: learning, determinism, chunking."""

import importlib.metadata
import json

import numpy as np
import pytest

from norml.presets import resolve_config
from norml.run_dir import package_versions
from norml.training import train
from norml.training.loggers import is_timing_key


def strip_timing(metrics):
    return [{k: v for k, v in m.items() if not is_timing_key(k)} for m in metrics]


@pytest.mark.slow
def test_norml_learns_point_shaped_within_a_few_dozen_iterations():
    result = train(resolve_config("point-shaped", "norml", overrides={"iterations": 80, "lr_schedule": "constant"}))
    post = np.array([m["post_return"] for m in result.metrics])
    first, last = post[:10].mean(), post[-10:].mean()
    # from about -15 (random policy) to clearly better; the full run reaches about -0.2
    assert last > first + 5.0, (first, last)
    assert last > -9.0


SMALL = dict(iterations=7, num_tasks=4, rollouts_per_task=5)


@pytest.mark.slow
def test_config_json_records_the_versions_of_the_numerical_stack(tmp_path, small_config):
    train(small_config(SMALL, iterations=1, eval_every=0), tmp_path / "run")
    meta = json.loads((tmp_path / "run" / "config.json").read_text())
    versions = meta["versions"]
    assert set(versions) == {"jax", "jaxlib", "optax", "numpy", "mujoco", "gymnasium"}
    for name, version in versions.items():  # all of them are installed where the tests run
        assert version == importlib.metadata.version(name), name
    assert meta["jax_version"] == versions["jax"]
    assert package_versions(("norml-no-such-package",)) == {"norml-no-such-package": "not installed"}


@pytest.mark.slow
def test_same_seed_gives_identical_metrics_and_chunking_does_not_matter(small_config):
    a = train(small_config(SMALL, iterations_per_call=10))
    b = train(small_config(SMALL, iterations_per_call=3))  # chunks of 3, 3 and a last one of 1
    assert strip_timing(a.metrics) == strip_timing(b.metrics)
    c = train(small_config(SMALL, seed=1))
    assert [m["post_return"] for m in c.metrics] != [m["post_return"] for m in a.metrics]


def read_events(run_dir):
    """Scalars of the TensorBoard event files, parsed from their TFRecord framing."""
    import struct

    from tensorboardX.proto import event_pb2

    scalars = {}
    for path in sorted((run_dir / "tensorboard").glob("events.out.tfevents.*")):
        data = path.read_bytes()
        offset = 0
        while offset < len(data):
            (length,) = struct.unpack("<Q", data[offset : offset + 8])
            event = event_pb2.Event.FromString(data[offset + 12 : offset + 12 + length])
            offset += 12 + length + 4
            for value in event.summary.value:
                scalars.setdefault(value.tag, []).append((event.step, value.simple_value))
    return scalars


@pytest.mark.slow
def test_tensorboard_events_and_timing_breakdown(tmp_path, small_config):
    result = train(small_config(SMALL, iterations=6, eval_every=3, eval_tasks=2, profile_every=3), tmp_path / "run")
    scalars = read_events(tmp_path / "run")
    post = [v for _, v in sorted(scalars["returns/train_post_adaptation"])]
    np.testing.assert_allclose(post, [m["post_return"] for m in result.metrics], rtol=1e-6)
    assert [s for s, _ in sorted(scalars["returns/heldout_post_adaptation"])] == [3, 6]
    for tag in (
        "loss/outer",
        "parameters/offset_norm",
        "timing/sampling_seconds",
        "timing/outer_update_seconds",
        "speed/env_steps_per_second",
        "parameters/inner_lr_norm",
    ):
        assert tag in scalars, tag
    profiled = [m for m in result.metrics if "time_sampling" in m]
    assert [m["iteration"] for m in profiled] == [3, 6]
    assert all(m["time_sampling"] > 0 and m["time_adaptation"] > 0 and m["time_outer_update"] > 0 for m in profiled)
    assert all(m["time_per_iteration"] > 0 for m in result.metrics)


@pytest.mark.slow
def test_metrics_rows_hold_the_documented_fields(small_config):
    result = train(small_config(SMALL, iterations=3))
    assert [m["iteration"] for m in result.metrics] == [1, 2, 3]
    for key in ("pre_return", "post_return", "env_steps", "wall_time", "outer_loss", "grad_norm", "offset_norm"):
        assert key in result.metrics[0]
    steps = [m["env_steps"] for m in result.metrics]
    assert steps == [4 * 5 * 10 * 2 * i for i in (1, 2, 3)]  # shaped: no early ends, cumulative


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["maml", "maml-offset", "maml-laf", "dr"])
def test_reward_based_and_ablation_presets_learn_on_point_shaped(algo):
    result = train(resolve_config("point-shaped", algo, overrides={"iterations": 150, "eval_every": 0}))
    pre = np.array([m["pre_return"] for m in result.metrics])
    post = np.array([m["post_return"] for m in result.metrics])
    if algo == "dr":  # no adaptation: the one robust policy itself must improve
        assert post[-20:].mean() > post[:20].mean() + 1.0
    else:  # the adapted policies clearly beat the meta-policy they were adapted from
        assert post[-20:].mean() > pre[-20:].mean() + 1.0
    assert np.all(np.isfinite(post))


@pytest.mark.parametrize(
    "env, algo", [("cartpole-sensor", "maml"), ("halfcheetah-motor", "maml-offset"), ("point-shaped", "norml")]
)
def test_training_program_calls_no_lapack_kernel(env, algo):
    # jaxlib >= 0.10's batched LAPACK kernels (jnp.linalg.solve) wait on XLA's CPU thread pool
    # from inside it: a vmapped cartpole/cheetah training hung forever on 2 cores. The baseline
    # solves in plain JAX ops, so the lowered program has no LAPACK custom call.
    import jax

    from norml.learner import Hyperparams, MetaLearner
    from norml.training.programs import make_chunk_runner

    config = resolve_config(env, algo, overrides={"num_tasks": 2, "rollouts_per_task": 2, "horizon": 5})
    learner = MetaLearner.from_config(config)
    keys = jax.numpy.stack([jax.random.key(0), jax.random.key(1)])
    state = jax.vmap(learner.init, in_axes=(0, None))(keys, Hyperparams.from_config(config))
    text = make_chunk_runner(learner, state).lower(state, 1).as_text()
    assert "func.func" in text and "lapack" not in text.lower()


def test_a_resumed_run_continues_the_same_wandb_run(tmp_path, small_config, monkeypatch):
    import sys
    import types

    inits = []

    class FakeRun:
        def log(self, row, step):
            pass

        def finish(self):
            pass

    fake = types.SimpleNamespace(init=lambda **kwargs: inits.append(kwargs) or FakeRun())
    monkeypatch.setitem(sys.modules, "wandb", fake)
    config = small_config(SMALL, iterations=2, eval_every=0, tensorboard=False, wandb_project="p", checkpoint_every=1)
    train(config, tmp_path / "run")
    train(config.replace(iterations=3), tmp_path / "run", resume=True)
    first, resumed = inits
    assert first["id"] == resumed["id"] and first["resume"] == resumed["resume"] == "allow"
    assert (tmp_path / "run" / "wandb_id").read_text().strip() == first["id"]
    train(config, tmp_path / "other")  # another run directory is another W&B run
    assert inits[2]["id"] != first["id"]
