"""The env registry: registration, MODULE:NAME, entry points, env_kwargs and the Gymnasium adapter."""

from __future__ import annotations

import importlib.metadata
import sys
import textwrap

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from norml import envs
from norml.config import TrainConfig, coerce, validate
from norml.envs import registry
from norml.envs.perturbations import ActuatorGain, GainParams, perturb
from norml.envs.point import PointMassEnv
from norml.errors import ConfigError
from norml.presets import resolve_config

TOY_MODULE = """
from norml import envs
from norml.envs.point import PointMassEnv


def make(gain_low=0.5):
    return envs.perturb(PointMassEnv(), envs.ActuatorGain(2, low=gain_low, flip=0.5), "{name}", 11)


envs.register("{name}", make, defaults={{"num_tasks": 3}}, gymnasium="toytest/{gym}-v0")
"""


@pytest.fixture(autouse=True)
def private_registry(monkeypatch):
    """Registrations made by a test stay in it: other tests see the built-in envs only."""
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))


def write_module(tmp_path, monkeypatch, module: str, name: str, gym: str) -> None:
    (tmp_path / f"{module}.py").write_text(textwrap.dedent(TOY_MODULE.format(name=name, gym=gym)))
    monkeypatch.syspath_prepend(str(tmp_path))


def test_register_make_and_options():
    spec = envs.register("test-gain-a", lambda low=0.5: perturb(PointMassEnv(), ActuatorGain(2, low=low), "x"))
    assert envs.spec("test-gain-a") is spec and "test-gain-a" in envs.names()
    assert envs.make("test-gain-a", low=0.2).perturbation.low == 0.2
    with pytest.raises(envs.UnknownEnvError, match="does not take the options"):
        envs.make("test-gain-a", hi=1.0)
    with pytest.raises(envs.UnknownEnvError, match="already registered"):
        envs.register("test-gain-a", lambda: PointMassEnv())
    envs.register("test-gain-a", PointMassEnv, replace=True)
    assert envs.make("test-gain-a") == PointMassEnv()
    for bad in ("", "a:b", " x"):
        with pytest.raises(envs.UnknownEnvError, match="must be a non-empty string"):
            envs.register(bad, PointMassEnv)
    with pytest.raises(envs.UnknownEnvError, match="unknown figure kinds"):
        envs.register("test-gain-b", PointMassEnv, figures={"movie"})
    with pytest.raises(envs.UnknownEnvError, match="unknown env 'nope'"):
        envs.make("nope")


def test_module_colon_name_imports_the_module(tmp_path, monkeypatch):
    write_module(tmp_path, monkeypatch, "toy_envs_colon", "toy-colon", "ToyColon")
    env = envs.make("toy_envs_colon:toy-colon", gain_low=0.25)
    assert env.name == "toy-colon" and env.perturbation.low == 0.25
    with pytest.raises(envs.UnknownEnvError, match="cannot import module 'no_such_module_x'"):
        envs.spec("no_such_module_x:thing")
    with pytest.raises(envs.UnknownEnvError, match="registered no env 'other'"):
        envs.spec("toy_envs_colon:other")
    # a config names it as given; validation imports and checks the options
    config = validate(TrainConfig(env="toy_envs_colon:toy-colon", env_kwargs=coerce("env_kwargs", "gain_low=0.3")))
    with pytest.raises(ConfigError, match="does not take the options"):
        validate(config.replace(env_kwargs=coerce("env_kwargs", "gain=0.3")))
    # no preset: the env's registered defaults and its own horizon and discount
    resolved = resolve_config("toy_envs_colon:toy-colon", "norml")
    assert (resolved.num_tasks, resolved.horizon, resolved.discount) == (3, 10, 0.9)
    assert resolve_config("toy_envs_colon:toy-colon", "dr").inner_lr_init == 0.0


def test_entry_points_register_installed_envs(tmp_path, monkeypatch):
    write_module(tmp_path, monkeypatch, "toy_envs_plugin", "toy-plugin", "ToyPlugin")
    (tmp_path / "toy_plugin_hook.py").write_text("def register_all():\n    import toy_envs_plugin  # noqa: F401\n")
    entry = importlib.metadata.EntryPoint("toy", "toy_plugin_hook:register_all", registry.ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "_entry_points_loaded", False)
    monkeypatch.setattr(
        registry.importlib.metadata,
        "entry_points",
        lambda group: [entry] if group == registry.ENTRY_POINT_GROUP else [],
    )
    assert envs.make("toy-plugin").name == "toy-plugin"
    broken = importlib.metadata.EntryPoint("bad", "toy_plugin_hook:missing", registry.ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "_entry_points_loaded", False)
    monkeypatch.setattr(registry.importlib.metadata, "entry_points", lambda group: [broken])
    with pytest.raises(envs.UnknownEnvError, match="entry point 'bad'"):
        envs.names()


def test_env_kwargs_parse_and_round_trip():
    kwargs = coerce("env_kwargs", "sim_backend=mjx, sim_threads=2,flag=true,name=abc")
    assert kwargs.as_dict() == {"flag": True, "name": "abc", "sim_backend": "mjx", "sim_threads": 2}
    config = TrainConfig(env="halfcheetah-motor", env_kwargs=kwargs.__class__((("sim_threads", 2),)))
    assert TrainConfig.from_dict(config.to_dict()) == config and hash(config) == hash(
        TrainConfig.from_dict(config.to_dict())
    )
    for bad in ("novalue", "1x=2"):
        with pytest.raises(ConfigError, match="env_kwargs"):
            coerce("env_kwargs", bad)
    # an env option is an env_kwargs entry, never a config field of its own
    with pytest.raises(ConfigError, match="unknown config field 'sim_backend'"):
        TrainConfig.from_dict({"env": "halfcheetah-motor", "sim_backend": "mujoco-batch"})


def test_the_generic_gymnasium_adapter_steps_the_functional_env(tmp_path, monkeypatch):
    write_module(tmp_path, monkeypatch, "toy_envs_gym", "toy-gym", "ToyGym")
    env = envs.make("toy_envs_gym:toy-gym")
    gym_env = gymnasium.make("toytest/ToyGym-v0", task=[-1.0, 0.5])
    from gymnasium.utils.env_checker import check_env

    check_env(gym_env.unwrapped, skip_render_check=True)
    observation, _ = gym_env.reset(seed=0)
    state, want = env.reset(jax.random.key(0), None)
    np.testing.assert_array_equal(observation, want)
    task = GainParams(jnp.array([-1.0, 0.5]))
    for t in range(env.horizon):
        action = np.array([np.cos(t), np.sin(t)], np.float32)
        observation, reward, terminated, truncated, _ = gym_env.step(action)
        result = env.step(state, jnp.asarray(action), task)
        state = result.state
        np.testing.assert_allclose(observation, result.observation, rtol=1e-6)
        assert reward == pytest.approx(float(result.reward), rel=1e-6)
        assert truncated == (t == env.horizon - 1)
    with pytest.raises(ValueError, match="takes a task of 2 value"):
        gymnasium.make("toytest/ToyGym-v0", task=[1.0])


def test_the_built_in_gymnasium_ids_come_from_the_one_table():
    """`import norml` registers the built-in Gymnasium ids from a table without importing JAX;
    the env registrations take theirs from the same table, and no built-in names another."""
    import gymnasium

    from norml.gymnasium_registry import GYMNASIUM, gymnasium_entry

    built_in = {
        name: envs.spec(name).gymnasium
        for name in envs.names()
        if envs.spec(name).gymnasium is not None and envs.spec(name).gymnasium.id.startswith("norml/")
    }
    assert built_in == GYMNASIUM
    for name, gym in GYMNASIUM.items():
        assert envs.spec(name).gymnasium is gym
        registered = gymnasium.registry[gym.id]
        assert (registered.entry_point, registered.kwargs) == gymnasium_entry(name, gym)


@pytest.mark.parametrize("algo", ["dr", "maml", "maml-offset", "maml-laf", "norml"])
def test_mujoco_families_have_presets_of_200_step_episodes(algo):
    from norml.presets import LOCOMOTION_FAMILIES

    assert set(LOCOMOTION_FAMILIES) <= set(envs.names())
    for family in LOCOMOTION_FAMILIES:
        config = resolve_config(family, algo)
        # the preset's horizon over the env's 1000, the registration's batch kept, DR without a step
        assert (config.horizon, config.discount) == (200, 0.99)
        assert config.num_tasks == (8 if family.endswith("-sensor") else 4)
        assert (config.inner_lr_init == 0.0) == (algo == "dr")
        assert config.log_std_init == (-1.0 if family.startswith("ant-") else 0.0)
        # a command-line field still wins over the preset
        assert resolve_config(family, algo, overrides={"horizon": 1000}).horizon == 1000


def test_module_name_envs_import_from_the_working_directory(tmp_path, monkeypatch):
    """A console script has no working directory on sys.path; MODULE:NAME still finds MODULE there."""
    package = tmp_path / "my_robots"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "reach.py").write_text(
        "from norml import envs\n"
        "from norml.envs.point import point_env\n"
        "envs.register('cwd-reach', point_env, description='registered from the working directory')\n"
    )
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    assert envs.spec("my_robots.reach:cwd-reach").name == "cwd-reach"
    assert sys.path[-1] == str(tmp_path)  # appended: nothing installed is shadowed
    with pytest.raises(envs.UnknownEnvError, match="cannot import module 'no_such_module'"):
        envs.spec("no_such_module:thing")
