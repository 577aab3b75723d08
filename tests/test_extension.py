"""A toy env from a module outside the package, through every command, with no edit to norml."""

from __future__ import annotations

import json
import textwrap

import gymnasium
import numpy as np
import pytest

from norml.cli import main

TOY = '''
"""A 1-D cart whose motor has an unknown sign and gain: its own Env class and registration."""
from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp

from norml import envs


class CartState(NamedTuple):
    x: jnp.ndarray


@dataclass(frozen=True)
class Cart(envs.Robot):
    name = "cart"
    observation_size = 1
    action_size = 1
    horizon = 8
    discount = 0.9

    def reset(self, key, task):
        return CartState(jnp.zeros(1)), jnp.zeros(1)

    def step(self, state, action, task):
        x = state.x + 0.25 * action
        return envs.StepResult(CartState(x), x, -jnp.abs(x[0] - 1.0), jnp.zeros((), bool))

    def normalize_observation(self, observation):
        return observation


def make(flip=0.5):
    return envs.perturb(Cart(), envs.ActuatorGain(1, low=0.8, high=1.2, flip=flip), "toy-cart", 5)


envs.register("toy-cart", make, defaults={"num_tasks": 2, "rollouts_per_task": 3}, gymnasium="toyext/Cart-v0")
'''


@pytest.fixture
def toy_module(tmp_path, monkeypatch):
    from norml.envs import registry

    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))  # the toy env stays in this test
    (tmp_path / "toy_ext_envs.py").write_text(textwrap.dedent(TOY))
    monkeypatch.syspath_prepend(str(tmp_path))
    return "toy_ext_envs:toy-cart"


@pytest.mark.slow
def test_a_user_env_trains_evaluates_adapts_rolls_out_and_draws(toy_module, tmp_path, capsys):
    run = tmp_path / "run"
    fields = ["--iterations", "4", "--eval-every", "2", "--eval-tasks", "2", "--checkpoint-every", "2"]
    assert main(["train", "--env", toy_module, "--algo", "norml", *fields, "--out", str(run), "--quiet"]) == 0
    config = json.loads((run / "config.json").read_text())["config"]
    assert config["env"] == toy_module and config["num_tasks"] == 2  # the registration's defaults
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert len(metrics) == 4 and "eval_post_return" in metrics[-1]

    assert main(["eval", str(run), "--rollouts", "1,3", "--json", str(tmp_path / "eval.json")]) == 0
    evaluation = json.loads((tmp_path / "eval.json").read_text())
    assert evaluation and "post" in json.dumps(evaluation)
    assert {"post_return", "offset_return"} <= set(evaluation["results"][0])  # norml: theta + offset scored too

    # a log recorded in the env's Gymnasium version (the generic adapter), without rewards
    env = gymnasium.make("toyext/Cart-v0", task=[-1.0])
    observations, actions, next_observations = [], [], []
    observation, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(8):
        action = rng.uniform(-1, 1, 1).astype(np.float32)
        next_observation, *_ = env.step(action)
        observations.append(observation), actions.append(action), next_observations.append(next_observation)
        observation = next_observation
    log = tmp_path / "log.npz"
    np.savez(log, observations=observations, actions=actions, next_observations=next_observations)
    adapted = tmp_path / "adapted"
    assert main(["adapt", str(run), "--transitions", str(log), "--out", str(adapted)]) == 0

    capsys.readouterr()
    assert main(["rollout", str(adapted), "--task", "-1.0", "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "toyext/Cart-v0" in out and "mean return over 2 episode(s)" in out
    assert main(["rollout", str(run), "--task", "1,2", "--episodes", "1"]) == 2  # one value, not two
    assert "takes a task of 1 value" in capsys.readouterr().err

    figures = tmp_path / "figures"
    assert main(["figures", str(run), "--out", str(figures), "--rollout-counts", "1,2"]) == 0
    drawn = {p.name for p in figures.iterdir()}
    assert any(name.startswith("learning_curves_toy-cart") for name in drawn)
    assert not any(name.startswith(("advantage", "trajectories", "pitch")) for name in drawn)
