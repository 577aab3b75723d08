"""Deployment: load a trained meta-policy, adapt it from recorded transitions, act.

    agent = norml.load("runs/cartpole-norml")                  # the latest checkpoint
    policy = agent.adapt(observations, actions, next_observations)  # (s, a, s') only, no rewards
    action = policy.act(observation)                           # numpy, for any Gymnasium loop
    policy.save("adapted/bias-0.1")                            # arrays + JSON, no pickle
    policy = norml.load("adapted/bias-0.1")                    # an adapted-policy directory

Transitions may come from anywhere (a robot's log, any simulator). Observations are in the env's
physical units (as the Gymnasium envs return them); the learner scales them itself. Arrays are
either one flat batch, shaped [N, obs] / [N, act] / [N, obs], or episode-shaped [K, H, ...] with
an optional `valid` mask [K, H] (False after an episode ended). A flat batch is one "episode"
of N steps (K = 1, H = N): NoRML's reward-free step does not depend on the episode structure,
but MAML's reward advantages do (returns-to-go run to the end of each episode, and the baseline
sees t / H), so for `maml`/`maml-offset` pass the episodes as [K, H, ...].

Which algorithms take rewards: `norml` and `maml-laf` adapt from (s, a, s') only and refuse
`rewards=` (they would have no effect); `maml` and `maml-offset` require `rewards=`; `dr` does not
adapt: `adapt` returns its meta-policy.

`read_transitions("log.npz")` reads such arrays from an .npz file, as `norml adapt --transitions`
does: `agent.adapt(**read_transitions("log.npz"))`. `record(policy, env, episodes)` runs a policy
in a Gymnasium env and returns its transitions in that form (`write_transitions` saves them, as
`norml record` does), for trying the whole path in simulation:

    data = norml.record(agent, gymnasium.make("norml/CartpoleSensorBias-v0", bias=0.1), 25)
    policy = agent.adapt(**data)                               # rewards only where the algo needs them
"""

from __future__ import annotations

import functools
import io
import json
import zipfile
from pathlib import Path
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np

import norml
from norml import run_dir
from norml.algorithms import get_algorithm
from norml.config import TrainConfig
from norml.errors import NormlError
from norml.fsutil import read_json, write_bytes_atomic, write_dir_atomic
from norml.learner import Hyperparams, MetaLearner, TrainState
from norml.networks import GaussianPolicy
from norml.rollouts import Batch, Transitions
from norml.training import checkpoint as ckpt

POLICY_FORMAT = "norml-adapted-policy"
POLICY_FORMAT_VERSION = 1
POLICY_ARRAYS = "policy.npz"
POLICY_META = "policy.json"


class DeployError(NormlError, ValueError):
    """Bad input to the deployment API (arrays, directories); the message names the problem."""


# ---------------------------------------------------------------------------------- policies
@functools.cache
def _compiled_act(policy: GaussianPolicy):
    """jit(observation -> action), compiled once per network (it normalizes observations itself),
    shared by all policies."""

    def act(params, observation, noise):
        return policy.act_with_noise(params, observation, noise)[0]

    return jax.jit(act)


def _policy_template(config: TrainConfig):
    learner = MetaLearner.from_config(config)
    return learner, jax.eval_shape(learner.policy.init, jax.random.key(0), config.log_std_init)


class AdaptedPolicy:
    """A Gaussian policy (meta-policy or adapted), acting on physical observations.

    `act` returns the mean action (`deterministic=True`) or a sample mean + std * noise, as a
    numpy float32 array. The raw action is not clipped: the envs clip to [-1, 1] themselves
    (as during training); clip it yourself for an actuator that does not.
    """

    def __init__(
        self, config: TrainConfig, params, *, adapted: bool, source: dict | None = None, seed: int | None = None
    ):
        self.config = config
        self.learner = MetaLearner.from_config(config)
        # acting is one small network per observation: on the CPU it is fastest, on any machine
        self.params = jax.device_put(params, jax.devices("cpu")[0])
        self.adapted = adapted
        self.source = dict(source or {})
        self._act = _compiled_act(self.learner.policy)
        self._rng = np.random.default_rng(seed)

    @property
    def observation_size(self) -> int:
        """The env's observation size `obs`."""
        return self.learner.env.observation_size

    @property
    def action_size(self) -> int:
        """The env's action size `act`."""
        return self.learner.env.action_size

    @property
    def std(self) -> np.ndarray:
        """The exploration standard deviation per action dimension."""
        return np.exp(np.asarray(self.learner.policy.log_std(self.params)))

    def act(self, observation, deterministic: bool = True, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """Action for one observation [obs] (or a batch [B, obs]) in physical units.

        `rng` (stochastic only): a numpy Generator, an int seeding a new one for this call, or
        None for the policy's own generator (from `seed` at construction; unseeded by default).
        """
        x = _numeric(observation, "observation")
        if x.shape[-1:] != (self.observation_size,) or x.ndim not in (1, 2):
            raise DeployError(
                f"observation must have shape ({self.observation_size},) or (B, {self.observation_size}), got {x.shape}"
            )
        if not np.all(np.isfinite(x)):
            raise DeployError("observation has non-finite values")
        x = x.astype(_FLOAT)
        shape = (*x.shape[:-1], self.action_size)
        if deterministic:
            noise = np.zeros(shape, _FLOAT)
        else:
            gen = (
                rng
                if isinstance(rng, np.random.Generator)
                else (self._rng if rng is None else np.random.default_rng(rng))
            )
            noise = gen.standard_normal(shape).astype(_FLOAT)
        return np.asarray(self._act(self.params, x, noise))

    __call__ = act

    # ------------------------------------------------------------------ save / load
    def save(self, directory: str | Path, force: bool = False) -> Path:
        """Write the parameters (policy.npz) and config (policy.json) to a new directory.

        An existing directory is refused unless `force`; the directory is written under a
        temporary name and renamed, so a crash never leaves a half-written policy.
        """
        out = Path(directory)
        if out.exists() and not force:
            raise DeployError(f"{str(out)!r} already exists; choose another directory (or force)")
        if out.exists() and not (out.is_dir() and (out / POLICY_META).is_file()):
            raise DeployError(f"{str(out)!r} exists and is not an adapted-policy directory; it is left as it is")
        payload, record = ckpt.encode_tree(self.params)
        meta = {
            "format": POLICY_FORMAT,
            "format_version": POLICY_FORMAT_VERSION,
            "norml_version": norml.__version__,
            "adapted": self.adapted,
            "source": self.source,
            "config": self.config.to_dict(),
            **record,
        }
        out.parent.mkdir(parents=True, exist_ok=True)
        # with force, the old policy is swapped out only once the new one is complete
        write_dir_atomic(out, {POLICY_ARRAYS: payload, POLICY_META: (json.dumps(meta, indent=1) + "\n").encode()})
        return out

    @classmethod
    def load(cls, directory: str | Path) -> AdaptedPolicy:
        """Read a directory written by `save`, refusing a tampered or incompatible one."""
        directory = Path(directory)
        where = f"adapted policy {str(directory)!r}"
        meta = read_json(directory / POLICY_META, where, DeployError)
        if not isinstance(meta, dict) or meta.get("format") != POLICY_FORMAT:
            raise DeployError(f"{where}: {POLICY_META} is not an adapted-policy file")
        if meta.get("format_version") != POLICY_FORMAT_VERSION:
            raise DeployError(
                f"{where} has format {meta.get('format_version')!r}; this norml reads format {POLICY_FORMAT_VERSION}"
            )
        try:
            config = TrainConfig.from_dict(meta["config"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DeployError(f"{where}: its config is not valid ({exc})") from None
        try:
            payload = (directory / POLICY_ARRAYS).read_bytes()
        except OSError as exc:
            raise DeployError(f"{where}: cannot read {POLICY_ARRAYS} ({exc.strerror})") from None
        _, template = _policy_template(config)
        params = ckpt.decode_tree(payload, meta.get("arrays_sha256"), template, where, DeployError)
        source = meta.get("source")
        source = source if isinstance(source, dict) else {}
        return cls(config, params, adapted=bool(meta.get("adapted")), source={**source, "loaded_from": str(directory)})

    def __repr__(self) -> str:
        kind = "adapted" if self.adapted else "meta"
        return f"AdaptedPolicy({kind}, env={self.config.env!r}, algo={self.config.algo!r})"


# ---------------------------------------------------------------------------------- inputs
_FLOAT = np.dtype(jnp.result_type(float))


def _numeric(value, name: str) -> np.ndarray:
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise DeployError(f"{name} is not an array ({exc})") from None
    if array.dtype.kind not in "iuf":
        raise DeployError(f"{name} must hold numbers (integer or float), got dtype {array.dtype}")
    return array


def _float_array(value, name: str, lead: tuple[int, ...] | None, size: int | None) -> np.ndarray:
    array = _numeric(value, name)
    want = f"(N, {size}) or (K, H, {size})" if size is not None else "(N,) or (K, H)"
    ndim_ok = array.ndim in ((2, 3) if size is not None else (1, 2))
    if not ndim_ok or (size is not None and array.shape[-1] != size):
        raise DeployError(f"{name} must have shape {want}, got {array.shape}")
    batch = array.shape[:-1] if size is not None else array.shape
    if lead is not None and batch != lead:
        raise DeployError(f"{name} has leading shape {batch}, but observations have {lead}")
    if 0 in batch:
        raise DeployError(f"{name} is empty (shape {array.shape})")
    if not np.all(np.isfinite(array)):
        bad = int(np.sum(~np.isfinite(array)))
        raise DeployError(f"{name} has {bad} non-finite value(s) (NaN or inf)")
    return array.astype(_FLOAT)


def _valid_mask(value, lead: tuple[int, ...]) -> np.ndarray:
    if value is None:
        return np.ones(lead, bool)
    array = np.asarray(value)
    if array.dtype.kind not in "biuf":
        raise DeployError(f"valid must be booleans (or 0/1), got dtype {array.dtype}")
    if array.shape != lead:
        raise DeployError(f"valid must have shape {lead} (the observations' leading shape), got {array.shape}")
    if array.dtype.kind != "b":
        if not np.all((array == 0) | (array == 1)):
            raise DeployError("valid must be booleans (or 0/1)")
        array = array.astype(bool)
    if not array.any():
        raise DeployError("valid marks no transition as valid: nothing to adapt from")
    return array


def transitions_from_arrays(
    env, observations, actions, next_observations, valid=None, rewards=None
) -> tuple[Transitions, np.ndarray | None]:
    """Checked, [K, H, ...]-shaped float32 Transitions (and rewards [K, H]) for `env`."""
    obs = _float_array(observations, "observations", None, env.observation_size)
    lead = obs.shape[:-1]
    act = _float_array(actions, "actions", lead, env.action_size)
    nxt = _float_array(next_observations, "next_observations", lead, env.observation_size)
    mask = _valid_mask(valid, lead)
    rew = _float_array(rewards, "rewards", lead, None) if rewards is not None else None
    if len(lead) == 1:  # one flat batch: one episode of N steps
        obs, act, nxt, mask = obs[None], act[None], nxt[None], mask[None]
        rew = rew[None] if rew is not None else None
    if rew is not None:
        rew = np.where(mask, rew, 0.0).astype(_FLOAT)
    return Transitions(_host(obs), _host(act), _host(nxt), _host(mask)), rew


def _host(array: np.ndarray) -> jax.Array:
    """A numpy array where the containers (Transitions, Batch) declare jax.Array: deploy keeps them
    on the host, and the jitted adaptation step takes numpy arrays as they are."""
    return cast(jax.Array, array)


TRANSITION_KEYS = ("observations", "actions", "next_observations")  # the arrays a transitions file must hold
OPTIONAL_KEYS = ("rewards", "valid")  # the arrays it may hold besides


def read_transitions(path: str | Path) -> dict[str, np.ndarray]:
    """The named arrays of a transitions file, as keyword arguments of `Agent.adapt`.

    `path` is an .npz archive (`np.savez`) of plain arrays: `observations` [N, obs] (physical
    units), `actions` [N, act] and `next_observations` [N, obs], or all three episode-shaped
    [K, H, ...]; optionally `valid` ([N] or [K, H]: False after an episode ended) and `rewards`
    (shaped like `valid`; required by maml and maml-offset, refused by norml and maml-laf). Returns
    {name: array} for exactly the names in the file, the arrays as stored: their shapes, dtypes and
    values are checked by `Agent.adapt`. Raises DeployError for a missing or unreadable file, a
    single .npy array, pickled objects, a missing array of TRANSITION_KEYS or an unknown name.
    """
    path = Path(path)
    if not path.is_file():
        raise DeployError(f"transitions file {str(path)!r} does not exist")
    try:
        data = np.load(path, allow_pickle=False)
        if not hasattr(data, "files"):  # an .npy file: one array, not a context manager
            raise DeployError(
                f"transitions file {str(path)!r} is a single .npy array, not an .npz archive of named arrays"
            )
        with data:
            names = list(data.files)
            missing = [k for k in TRANSITION_KEYS if k not in names]
            if missing:
                raise DeployError(
                    f"transitions file {str(path)!r} lacks {', '.join(missing)} "
                    f"(needs {', '.join(TRANSITION_KEYS)}; optional {', '.join(OPTIONAL_KEYS)})"
                )
            extra = [k for k in names if k not in TRANSITION_KEYS + OPTIONAL_KEYS]
            if extra:
                raise DeployError(
                    f"transitions file {str(path)!r} has unknown arrays {', '.join(extra)} "
                    f"(allowed: {', '.join(TRANSITION_KEYS + OPTIONAL_KEYS)})"
                )
            return {k: data[k] for k in names}
    except DeployError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise DeployError(f"transitions file {str(path)!r} is not a readable .npz of plain arrays ({exc})") from None


def write_transitions(path: str | Path, arrays: dict[str, np.ndarray], force: bool = False) -> Path:
    """Write `arrays` (as `record` returns them) to the .npz file `path`, which `read_transitions`
    and `norml adapt --transitions` read; returns the path.

    An existing `path` is refused unless `force` (DeployError, the file left as it is); the
    archive is written to a temporary file and renamed, so a crash never leaves a partial file.
    Only the names of TRANSITION_KEYS and OPTIONAL_KEYS are written, as plain arrays (no pickle).
    """
    path = Path(path)
    problem = transitions_path_problem(path, force)
    if problem is not None:
        raise DeployError(problem)
    missing = [k for k in TRANSITION_KEYS if k not in arrays]
    extra = [k for k in arrays if k not in TRANSITION_KEYS + OPTIONAL_KEYS]
    if missing or extra:
        raise DeployError(f"transitions lack {missing} or have unknown arrays {extra}")
    buffer = io.BytesIO()
    plain: dict[str, Any] = {k: np.asarray(v) for k, v in arrays.items()}
    objects = [k for k, v in plain.items() if v.dtype.hasobject]
    if objects:  # they would be pickled, and read_transitions refuses pickles
        raise DeployError(f"transitions {', '.join(objects)} hold Python objects, not numbers")
    np.savez_compressed(buffer, **plain)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, buffer.getvalue())
    return path


def transitions_path_problem(path: str | Path, force: bool = False) -> str | None:
    """Why a transitions file cannot be written at `path` (not .npz, a directory, an existing file
    without `force`), or None."""
    path = Path(path)
    if path.suffix != ".npz":
        return f"{str(path)!r}: a transitions file is an .npz archive, so its name must end in .npz"
    if path.is_dir():
        return f"{str(path)!r} is a directory"
    if path.exists() and not force:
        return f"{str(path)!r} already exists; choose another file (or force)"
    return None


# ---------------------------------------------------------------------------------- recording
def record(
    policy: AdaptedPolicy | Agent,
    env,
    episodes: int,
    seed: int = 0,
    deterministic: bool = False,
    rewards: bool | None = None,
    max_steps: int | None = None,
) -> dict[str, np.ndarray]:
    """Run `policy` in the Gymnasium env `env` for `episodes` episodes and return the transitions,
    as keyword arguments of `Agent.adapt`: `agent.adapt(**record(agent.policy, env, 25))`.

    `policy`: an AdaptedPolicy, or an Agent (its meta-policy, what explores before adapting).
    `env`: a Gymnasium env whose flat observations and actions have the policy's sizes.
    `seed` seeds the first reset (later episodes go on from the env's generator) and the action
    noise; `deterministic` acts with the mean action (stochastic by default, as training explores).
    `rewards`: also return the rewards; None (the default) returns them exactly when the policy's
    algorithm adapts from rewards (maml, maml-offset), so that `agent.adapt(**data)` works for
    every algorithm (norml and maml-laf refuse rewards). `max_steps` cuts each episode after that
    many steps (None: until the env terminates or truncates it).

    Returns, with K = episodes and H = the longest episode's length:
      observations [K, H, obs] float32, physical units, as the env returns them
      actions [K, H, act] float32, the policy's raw actions (unclipped; the env clips them)
      next_observations [K, H, obs] float32
      valid [K, H] bool, False after an episode ended (those entries are zeros)
      rewards [K, H] float32 (only when returned, see `rewards`)
    """
    import gymnasium

    if isinstance(policy, Agent):
        policy = policy.policy
    if not isinstance(policy, AdaptedPolicy):
        raise DeployError(f"record needs an AdaptedPolicy or an Agent, got {type(policy).__name__}")
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise DeployError(f"episodes must be an integer >= 1, got {episodes!r}")
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1):
        raise DeployError(f"max_steps must be an integer >= 1 or None, got {max_steps!r}")
    try:
        sizes = gymnasium.spaces.flatdim(env.observation_space), gymnasium.spaces.flatdim(env.action_space)
    except (AttributeError, TypeError, ValueError, NotImplementedError) as exc:
        raise DeployError(f"record needs a Gymnasium env with flat observation and action spaces ({exc})") from None
    if sizes != (policy.observation_size, policy.action_size):
        raise DeployError(
            f"the policy was trained on {policy.config.env} ({policy.observation_size} observations, "
            f"{policy.action_size} actions); the env has {sizes[0]} and {sizes[1]}"
        )
    if rewards is None:
        rewards = get_algorithm(policy.config.algo).needs_rewards_to_adapt
    rng = np.random.default_rng(seed)
    runs: list[list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]] = []
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed if episode == 0 else None)
        observation = np.asarray(observation, np.float32).reshape(-1)
        steps, done = [], False
        while not done:
            action = policy.act(observation, deterministic=deterministic, rng=rng)
            next_observation, reward, terminated, truncated, _ = env.step(action)
            next_observation = np.asarray(next_observation, np.float32).reshape(-1)
            steps.append((observation, action, next_observation, float(reward)))
            observation = next_observation
            done = bool(terminated or truncated) or (max_steps is not None and len(steps) >= max_steps)
        runs.append(steps)
    horizon = max(len(steps) for steps in runs)
    obs_size, act_size = sizes
    out = {
        "observations": np.zeros((episodes, horizon, obs_size), np.float32),
        "actions": np.zeros((episodes, horizon, act_size), np.float32),
        "next_observations": np.zeros((episodes, horizon, obs_size), np.float32),
        "valid": np.zeros((episodes, horizon), bool),
    }
    reward_array = np.zeros((episodes, horizon), np.float32)
    for k, steps in enumerate(runs):
        for t, (s, a, s2, r) in enumerate(steps):
            out["observations"][k, t], out["actions"][k, t], out["next_observations"][k, t] = s, a, s2
            out["valid"][k, t], reward_array[k, t] = True, r
    if rewards:
        out["rewards"] = reward_array
    return out


# ---------------------------------------------------------------------------------- the agent
def _adapt_like_training(learner: MetaLearner, params, hyper: Hyperparams, tiled: Batch):
    """theta_i of one task by the very program training runs: `adapt_tasks` vmapped over the
    config's M task slots, which the caller fills with copies of the batch (on the host: XLA
    would simplify a broadcast inside the program); slot 0 is returned. XLA's reductions depend
    on the batch shape, so this is what makes the result bitwise equal to training's."""
    return jax.tree_util.tree_map(lambda a: a[0], learner.adapt_tasks(params, hyper, tiled))


class Agent:
    """A trained meta-learner: its meta-parameters and the adaptation rule of its algorithm."""

    def __init__(self, state: TrainState, config: TrainConfig, run_dir: str | Path | None = None):
        self.config = config
        self.state = state
        self.learner = MetaLearner.from_config(config)
        self.params = state.params
        self.iteration = int(state.iteration)
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self._adapt = jax.jit(functools.partial(_adapt_like_training, self.learner))

    @property
    def algorithm(self) -> str:
        """The training algorithm's name (config `algo`, e.g. "norml")."""
        return self.config.algo

    @property
    def needs_rewards(self) -> bool:
        """True for maml/maml-offset: adaptation needs rewards; norml/maml-laf never take them."""
        return self.learner.algorithm.needs_rewards_to_adapt

    def _source(self, **extra) -> dict[str, Any]:
        return {"run_dir": str(self.run_dir) if self.run_dir else None, "iteration": self.iteration, **extra}

    @functools.cached_property
    def policy(self) -> AdaptedPolicy:
        """The meta-policy theta, unadapted (what explores, and what `dr` deploys); one object,
        so that its default random generator carries on from call to call."""
        return AdaptedPolicy(self.config, self.params["policy"], adapted=False, source=self._source())

    def adapt(self, observations, actions, next_observations, rewards=None, valid=None) -> AdaptedPolicy:
        """One inner step of the algorithm from recorded transitions (see the module docstring)."""
        algo = self.learner.algorithm
        if rewards is not None and not algo.needs_rewards_to_adapt:
            why = (
                "it does not adapt" if not algo.adapts else "it adapts from (s, a, s') only, with its learned advantage"
            )
            raise DeployError(f"rewards are not used by {algo.name} ({why}); call adapt without rewards=")
        if rewards is None and algo.needs_rewards_to_adapt:
            raise DeployError(
                f"{algo.name} adapts from rewards: pass rewards= (shaped like valid, [N] or [K, H]); "
                "norml and maml-laf adapt without rewards"
            )
        transitions, rew = transitions_from_arrays(
            self.learner.env, observations, actions, next_observations, valid, rewards
        )
        used = int(transitions.valid.sum())
        if not algo.adapts:
            return AdaptedPolicy(self.config, self.params["policy"], adapted=False, source=self._source(transitions=0))
        if rew is None:
            rew = np.zeros(transitions.valid.shape, _FLOAT)  # a placeholder the reward-free step never reads
        zeros = np.zeros(transitions.valid.shape, _FLOAT)
        batch = Batch(transitions, _host(rew), _host(np.zeros(transitions.valid.shape, bool)), _host(zeros), {})
        m = self.config.num_tasks
        tiled = jax.tree_util.tree_map(lambda a: np.ascontiguousarray(np.broadcast_to(a[None], (m, *a.shape))), batch)
        adapted = self._adapt(self.params, self.state.hyperparams, tiled)
        return AdaptedPolicy(self.config, adapted, adapted=True, source=self._source(transitions=used))

    def __repr__(self) -> str:
        return f"Agent(env={self.config.env!r}, algo={self.config.algo!r}, iteration={self.iteration})"


def is_policy_dir(path: str | Path) -> bool:
    """True when `path` is an adapted-policy directory (it holds policy.json)."""
    return (Path(path) / POLICY_META).is_file()


def load(path: str | Path, checkpoint: int | None = None) -> Agent | AdaptedPolicy:
    """An Agent from a run directory (its latest checkpoint, or iteration `checkpoint`), or the
    AdaptedPolicy saved in an adapted-policy directory."""
    path = Path(path)
    if not path.exists():
        raise DeployError(f"{str(path)!r} does not exist")
    if is_policy_dir(path):
        if checkpoint is not None:
            raise DeployError(f"{str(path)!r} is an adapted policy: it has no checkpoints to choose from")
        return AdaptedPolicy.load(path)
    state, config = ckpt.load(run_dir.checkpoint_dir(path, checkpoint))
    return Agent(state, config, path)
