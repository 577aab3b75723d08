"""Networks as pure functions over parameter pytrees.

Parameters are plain dicts and lists of arrays, so that every transform (grad, vmap, the
inner-loop update, Adam, checkpointing) treats them as ordinary pytrees.

Each network takes physical observations: its `preprocess` (the env's
`normalize_observation`, set by `MetaLearner.from_config`; None is the identity) maps them
onto the scale its layers see, inside every method, so no caller normalizes.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

Params = Any
Preprocess = Callable[[jax.Array], jax.Array]  # observation -> network input; a hashable callable


def _preprocessed(preprocess: Preprocess | None, observation: jax.Array) -> jax.Array:
    return observation if preprocess is None else preprocess(observation)


ADVANTAGE_INPUTS = ("transition", "delta", "delta_products")  # AdvantageNetwork.inputs

ACTIVATIONS = {
    "tanh": jnp.tanh,
    "relu": jax.nn.relu,
    "identity": lambda x: x,
}


def init_mlp(key: jax.Array, sizes: Sequence[int], init_std: float) -> list[dict]:
    """Dense layers `sizes[0] -> ... -> sizes[-1]`: truncated-normal weights, zero biases.

    Returns one dict per layer: `w` `[n_in, n_out]` (truncated at 2 std, times `init_std`) and
    `b` `[n_out]`.
    """
    layers = []
    layer_keys = jax.random.split(key, len(sizes) - 1)
    for layer_key, (n_in, n_out) in zip(layer_keys, itertools.pairwise(sizes), strict=True):
        w = init_std * jax.random.truncated_normal(layer_key, -2.0, 2.0, (n_in, n_out))
        layers.append({"w": w, "b": jnp.zeros(n_out)})
    return layers


def apply_mlp(layers: list[dict], x: jax.Array, activation: str) -> jax.Array:
    """`x` `[..., sizes[0]]` -> `[..., sizes[-1]]`; hidden layers use `activation`, the output layer is linear."""
    act = ACTIVATIONS[activation]
    lead = x.shape[:-1]
    x = x.reshape(-1, x.shape[-1])  # 2-D matmuls: XLA's CPU dots need no layout transposes then
    for layer in layers[:-1]:
        x = act(x @ layer["w"] + layer["b"])
    last = layers[-1]
    return (x @ last["w"] + last["b"]).reshape(*lead, -1)


@dataclass(frozen=True)
class GaussianPolicy:
    """pi_theta(a|s) = N(mu_theta(s), diag(exp(log_std))^2), log-std as standalone variables."""

    observation_size: int
    action_size: int
    hidden: tuple[int, ...] = (50, 50)
    activation: str = "tanh"
    shared_log_std: bool = False  # the reference's single scalar for all action dims
    init_std: float = 0.1
    # "tanh" bounds the mean to the action box: with a clipped env a mean far outside it gets no
    # gradient signal back (every sample acts the same), which trapped point-sparse trainings
    mean_squash: str = "none"
    # applied to every observation before the mean network (e.g. env.normalize_observation)
    preprocess: Preprocess | None = None

    def init(self, key: jax.Array, log_std_init: float | jax.Array) -> Params:
        """theta: the mean MLP's weights and the log-stds `[act]` (`[1]` shared), all
        `log_std_init` (a hyperparameter: traced, it stays out of the compiled program)."""
        sizes = (self.observation_size, *self.hidden, self.action_size)
        log_std_size = 1 if self.shared_log_std else self.action_size
        return {
            "mean": init_mlp(key, sizes, self.init_std),
            "log_std": jnp.full((log_std_size,), log_std_init, dtype=jnp.result_type(float)),
        }

    def mean(self, params: Params, observation: jax.Array) -> jax.Array:
        """mu_theta(s): physical observations `[..., obs]` -> mean actions `[..., act]`."""
        mean = apply_mlp(params["mean"], _preprocessed(self.preprocess, observation), self.activation)
        return jnp.tanh(mean) if self.mean_squash == "tanh" else mean

    def log_std(self, params: Params) -> jax.Array:
        """The log-stds `[act]` (a shared scalar broadcast to every action dimension)."""
        return jnp.broadcast_to(params["log_std"], (self.action_size,))

    def sample(self, params: Params, observation: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """A sampled action `[..., act]` for `observation` `[..., obs]`, and its log-probability `[...]`."""
        noise = jax.random.normal(key, (*observation.shape[:-1], self.action_size), observation.dtype)
        return self.act_with_noise(params, observation, noise)

    def act_with_noise(self, params: Params, observation: jax.Array, noise: jax.Array) -> tuple[jax.Array, jax.Array]:
        """mean + std * noise for standard-normal `noise` `[..., act]`, and its log-probability `[...]`.

        `observation` is `[..., obs]`; the action is `[..., act]`, unclipped.

        With the parameters bound (`functools.partial(policy.act_with_noise, params)`) this is
        the policy callable `act(observation, noise)` that `norml.rollouts` unrolls.
        """
        mean = self.mean(params, observation)
        log_std = self.log_std(params)
        action = mean + jnp.exp(log_std) * noise
        log_prob = -0.5 * jnp.sum(noise**2, -1) - jnp.sum(log_std) - 0.5 * self.action_size * math.log(2 * math.pi)
        return action, log_prob

    def log_prob(self, params: Params, observation: jax.Array, action: jax.Array) -> jax.Array:
        """log pi_theta(a|s): `observation` `[..., obs]` and `action` `[..., act]` -> `[...]`."""
        mean = self.mean(params, observation)
        log_std = self.log_std(params)
        z = (action - mean) * jnp.exp(-log_std)
        return -0.5 * jnp.sum(z**2, -1) - jnp.sum(log_std) - 0.5 * self.action_size * math.log(2 * math.pi)


@dataclass(frozen=True)
class AdvantageNetwork:
    """The learned advantage A_psi(s, a, s') as an MLP of features of one transition.

    `inputs` picks the features, with x = preprocess(s) and x' = preprocess(s'):
      "transition"      [x', x, a] (the paper's and the reference's);
      "delta"           [x' - x, x, a]: the change that the action caused, given directly;
      "delta_products"  [x' - x, x, a, a (x) (x' - x)]: also every product of an action
                        component with a component of the change, so that a first layer can
                        read how the dynamics answer each actuator (a sign flip of a motor
                        flips the sign of those products) without having to learn the products.
    """

    observation_size: int
    action_size: int
    hidden: tuple[int, ...] = (50, 50)
    activation: str = "relu"
    init_std: float = 0.1
    inputs: str = "transition"
    # applied to s and s' before the network (e.g. env.normalize_observation)
    preprocess: Preprocess | None = None

    def __post_init__(self):
        if self.inputs not in ADVANTAGE_INPUTS:
            raise ValueError(f"inputs must be one of {', '.join(ADVANTAGE_INPUTS)}, got {self.inputs!r}")

    @property
    def input_size(self) -> int:
        """The width of `features`: 2 * obs + act, plus obs * act for "delta_products"."""
        products = self.observation_size * self.action_size if self.inputs == "delta_products" else 0
        return 2 * self.observation_size + self.action_size + products

    def features(self, observation: jax.Array, action: jax.Array, next_observation: jax.Array) -> jax.Array:
        """The network's input `[..., input_size]` for `observation`, `next_observation`
        `[..., obs]` (physical units) and `action` `[..., act]`."""
        x = _preprocessed(self.preprocess, observation)
        x_next = _preprocessed(self.preprocess, next_observation)
        if self.inputs == "transition":
            return jnp.concatenate([x_next, x, action], axis=-1)
        delta = x_next - x
        parts = [delta, x, action]
        if self.inputs == "delta_products":
            products = action[..., :, None] * delta[..., None, :]  # [..., act, obs]
            parts.append(products.reshape(*products.shape[:-2], -1))
        return jnp.concatenate(parts, axis=-1)

    def init(self, key: jax.Array) -> Params:
        """psi: the MLP `input_size -> hidden -> 1` (`init_mlp`'s list of layers)."""
        return init_mlp(key, (self.input_size, *self.hidden, 1), self.init_std)

    def __call__(
        self, params: Params, observation: jax.Array, action: jax.Array, next_observation: jax.Array
    ) -> jax.Array:
        """A_psi(s, a, s'): `observation` and `next_observation` `[..., obs]` (physical units),
        `action` `[..., act]` -> the advantages `[...]`."""
        return apply_mlp(params, self.features(observation, action, next_observation), self.activation)[..., 0]
