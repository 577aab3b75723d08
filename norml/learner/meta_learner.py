"""The meta-learner: one implementation of DR, MAML, MAML+offset, MAML+LAF and NoRML.

Meta-parameters (a dict pytree, only trainable entries):
  policy     theta = (theta_mu, theta_sigma): the exploring meta-policy
  offset     theta_offset, same structure as theta (algorithms with an offset)
  inner_lr   alpha: a scalar or, for Meta-SGD, one tensor per policy tensor (when learned)
  advantage  psi: the learned advantage network A_psi (algorithms with a learned advantage)

Inner step, once per task (paper eq. 13):
  theta_i = theta + theta_offset - alpha * grad_theta L_inner(theta, D_train_i)
Outer step: PPO's clipped surrogate on D_test_i (sampled by theta_i) with reward advantages,
differentiated through theta_i into theta, theta_offset, alpha and psi, then Adam.

Every per-task function works on arrays with a leading task axis through `vmap`, so that axis
is the one to shard across devices: inside a `shard_map` over the mesh axis `task_axis`, each
device samples and adapts its slice of the tasks (with the keys the whole batch would give
them) and the means over tasks become `pmean`s (norml.parallel). Observations stay physical throughout: the networks
normalize them themselves (their `preprocess`), and only the reward baseline's features are
normalized here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import optax

from norml import envs
from norml.algorithms import Algorithm, get_algorithm
from norml.config import TrainConfig
from norml.envs.base import Env, Task
from norml.envs.single_task import SingleTaskEnv
from norml.learner import ppo_epochs, task_axis
from norml.learner.advantages import normalize_advantages, reward_advantages
from norml.learner.losses import inner_surrogate, ppo_clipped_surrogate
from norml.learner.policy_gradient import policy_gradient
from norml.learner.state import HYPERPARAMETERS, TRACED, NormalizeObservation, TrainState
from norml.networks import AdvantageNetwork, GaussianPolicy, Params
from norml.rollouts import Batch, Policy, Transitions, episode_returns, rollout_tasks

tree_map = jax.tree_util.tree_map


def _zero_policy(action_size: int):
    """make_policy for the policy that always sends the zero command (a log-prob of 0)."""

    def make_policy(_params) -> Policy:
        def act(observation, noise):
            del noise
            return jnp.zeros((*observation.shape[:-1], action_size), observation.dtype), jnp.zeros(
                observation.shape[:-1], observation.dtype
            )

        return act

    return make_policy


@dataclass(frozen=True)
class MetaLearner:
    """One algorithm on one env: its networks, inner step, outer step and meta-iteration.

    Build it with `MetaLearner.from_config(config)`. Its per-task methods take one task's
    arrays `[K, H, ...]`; `sample`, `adapt_tasks`, `outer_loss`, `evaluate` and `iteration` take
    a leading task axis `[M, ...]`.
    """

    config: TrainConfig
    env: Env
    algorithm: Algorithm
    policy: GaussianPolicy
    advantage_net: AdvantageNetwork | None
    task_axis: str | None = None  # the mesh axis the tasks are sharded over (inside shard_map), or None
    # the traced values of HYPERPARAMETERS inside a program (`bind`); None: the config's
    hyperparams: dict[str, jax.Array] | None = dataclasses.field(default=None, compare=False, repr=False)

    @classmethod
    def from_config(cls, config: TrainConfig, env: Env | None = None) -> MetaLearner:
        """The learner of `config`, on `env` if given (else the registered `config.env`)."""
        env = env if env is not None else envs.make(config.env, **config.env_options)
        if config.single_task >= 0:  # an oracle: one held-out task as the whole distribution
            env = SingleTaskEnv(env, config.single_task, config.eval_tasks)
        algorithm = get_algorithm(config.algo)
        preprocess = NormalizeObservation(env)  # the networks see normalized observations
        policy = GaussianPolicy(
            env.observation_size,
            env.action_size,
            hidden=config.policy_hidden,
            activation=config.policy_activation,
            log_std_init=config.log_std_init,
            shared_log_std=config.shared_log_std,
            init_std=config.init_std,
            mean_squash=config.policy_mean_squash,
            preprocess=preprocess,
        )
        advantage_net = None
        if algorithm.learned_advantage:
            advantage_net = AdvantageNetwork(
                env.observation_size,
                env.action_size,
                hidden=config.advantage_hidden,
                activation=config.advantage_activation,
                inputs=config.advantage_inputs,
                init_std=config.init_std,
                preprocess=preprocess,
            )
        return cls(config, env, algorithm, policy, advantage_net)

    # ------------------------------------------------------------------ parameters
    def init_params(self, key: jax.Array) -> Params:
        """The initial meta-parameters: a dict with `policy` and, as the algorithm has them,
        `offset` (zeros like the policy), `inner_lr` (a scalar or a pytree like the policy) and
        `advantage`."""
        policy_key, advantage_key = jax.random.split(key)
        hyperparams = self._hyperparams()
        theta = self.policy.init(policy_key, hyperparams["log_std_init"])
        params = {"policy": theta}
        if self.algorithm.offset:
            params["offset"] = tree_map(jnp.zeros_like, theta)
        alpha = hyperparams["inner_lr_init"]
        if self.algorithm.adapts and self.config.inner_lr_type == "scalar":
            params["inner_lr"] = jnp.asarray(alpha, jnp.result_type(float))
        elif self.algorithm.adapts and self.config.inner_lr_type == "per_parameter":
            params["inner_lr"] = tree_map(lambda p: jnp.full_like(p, alpha), theta)
        if self.advantage_net is not None:
            params["advantage"] = self.advantage_net.init(advantage_key)
        return params

    # ------------------------------------------------------------------ hyperparameters as data
    def hyperparameters(self) -> dict[str, jax.Array]:
        """The config's HYPERPARAMETERS as scalars of the default float: a TrainState's `hyperparams`.

        Strongly typed, so that no path (a sharded state loses weak types) computes with them at
        another precision, e.g. Adam's linear schedule in float32 beside float64 parameters."""
        dtype = jnp.result_type(float)
        return {name: jnp.asarray(getattr(self.config, name), dtype) for name in HYPERPARAMETERS}

    def bind(self, hyperparams: dict[str, jax.Array]) -> MetaLearner:
        """This learner reading HYPERPARAMETERS from `hyperparams` (traced inside a program)."""
        return dataclasses.replace(self, hyperparams=hyperparams)

    def structure(self) -> MetaLearner:
        """This learner without the values of HYPERPARAMETERS: equal (and hashing equal) for every
        config that differs only in them, so one compiled program serves them all."""
        traced = dict.fromkeys(HYPERPARAMETERS, TRACED)
        policy = dataclasses.replace(self.policy, log_std_init=TRACED)
        return dataclasses.replace(self, config=self.config.replace(**traced), policy=policy, hyperparams=None)

    def _hyperparams(self) -> dict[str, jax.Array]:
        return self.hyperparams if self.hyperparams is not None else self.hyperparameters()

    @property
    def optimizer(self) -> optax.GradientTransformation:
        c = self.config
        beta = self._hyperparams()["outer_lr"]
        steps = c.iterations * c.ppo_epochs * c.ppo_minibatches
        lr = optax.linear_schedule(beta, 0.0, steps) if c.lr_schedule == "linear" else beta
        adam = optax.adam(lr, b1=c.adam_b1, b2=c.adam_b2, eps=c.adam_eps)
        return optax.chain(optax.clip_by_global_norm(c.max_grad_norm), adam) if c.max_grad_norm > 0 else adam

    def init(self, key: jax.Array) -> TrainState:
        """The TrainState of iteration 0: `init_params`, Adam's state and the run's key."""
        init_key, run_key = jax.random.split(key)
        params = self.init_params(init_key)
        zero = jnp.zeros((), jnp.int32)
        return TrainState(params, self.optimizer.init(params), run_key, zero, self._hyperparams())

    def inner_lr(self, params: Params):
        """alpha: a scalar, or a pytree shaped like the policy (Meta-SGD)."""
        if "inner_lr" in params:
            return params["inner_lr"]
        return self._hyperparams()["inner_lr_init"] if self.algorithm.adapts else jnp.zeros(())

    # ------------------------------------------------------------------ the task axis
    def local_tasks(self, tree):
        """This device's slice of a leading task axis: all of it unless the tasks are sharded."""
        return task_axis.local_slice(tree, self.task_axis)

    def task_mean(self, tree):
        """The mean over all tasks of per-device means (equal shards): a pmean when sharded."""
        return task_axis.mean(tree, self.task_axis)

    # ------------------------------------------------------------------ inner step
    def _inner_loss(self, theta: Params, advantage_params: Params, data: tuple) -> jax.Array:
        """L_inner(theta) of one task; A_psi's weights (or None) and the data are separate inputs."""
        observations, actions, next_observations, valid, reward_advantages = data
        log_probs = self.policy.log_prob(theta, observations, actions)
        if advantage_params is None:
            advantages = reward_advantages
        else:
            advantages = self._masked_advantage(advantage_params, observations, actions, next_observations, valid)
        return inner_surrogate(log_probs, advantages, valid, self.config.inner_surrogate)

    def _inner_step(
        self, params: Params, transitions: Transitions, reward_advantages: jax.Array | None, with_offset: bool = True
    ) -> Params:
        theta = params["policy"]
        t = transitions
        data = (t.observations, t.actions, t.next_observations, t.valid, reward_advantages)
        grads = policy_gradient(self._inner_loss, theta, params.get("advantage"), data)
        if self.config.first_order:
            grads = jax.lax.stop_gradient(grads)
        alpha = self.inner_lr(params)
        if isinstance(alpha, dict):
            adapted = tree_map(lambda p, a, g: p - a * g, theta, alpha, grads)
        else:
            adapted = tree_map(lambda p, g: p - alpha * g, theta, grads)
        if self.algorithm.offset and with_offset:
            adapted = tree_map(jnp.add, adapted, params["offset"])
        return adapted

    def learned_advantages(self, params: Params, transitions: Transitions) -> jax.Array:
        """A_psi(s, a, s') for every transition [..., H], as the inner step sees it (for analysis)."""
        t = transitions
        return self._masked_advantage(params["advantage"], t.observations, t.actions, t.next_observations, t.valid)

    def _masked_advantage(self, psi: Params, observations, actions, next_observations, valid) -> jax.Array:
        assert self.advantage_net is not None, "only algorithms with a learned advantage have A_psi"
        return jnp.where(valid, self.advantage_net(psi, observations, actions, next_observations), 0.0)

    def adapt_without_rewards(self, params: Params, transitions: Transitions, with_offset: bool = True) -> Params:
        """NoRML's inner step for one task: sees (s, a, s') only; rewards cannot reach it."""
        assert self.algorithm.learned_advantage
        return self._inner_step(params, transitions, None, with_offset)

    def adapt_with_rewards(
        self, params: Params, transitions: Transitions, rewards: jax.Array, with_offset: bool = True
    ) -> Params:
        """MAML's inner step for one task: reward advantages from the per-task baseline."""
        assert self.algorithm.needs_rewards_to_adapt
        advantages = self.baseline_advantages(transitions, rewards)
        if self.config.normalize_inner_advantages:
            advantages = normalize_advantages(advantages, transitions.valid)
        return self._inner_step(params, transitions, advantages, with_offset)

    def adapt(self, params: Params, batch: Batch, with_offset: bool = True) -> Params:
        """theta_i for one task from its D_train (shape [K, H, ...]).

        `with_offset=False` for the later steps of a chained adaptation: the offset belongs to
        the first step from the meta-policy only.
        """
        if not self.algorithm.adapts:
            return params["policy"]
        if self.algorithm.learned_advantage:
            return self.adapt_without_rewards(params, batch.transitions, with_offset)
        return self.adapt_with_rewards(params, batch.transitions, batch.rewards, with_offset)

    def baseline_advantages(self, transitions: Transitions, rewards: jax.Array) -> jax.Array:
        """Returns-to-go minus the linear feature baseline fit on this batch, [K, H] for one task.

        The one consumer of normalized observations outside the networks: the baseline's
        features are polynomials of the normalized observations.
        """
        c = self.config
        x = self.env.normalize_observation(transitions.observations)
        return reward_advantages(
            x, rewards, transitions.valid, c.discount, c.horizon, c.baseline_ridge, c.whiten_baseline_targets
        )

    # ------------------------------------------------------------------ outer step
    def outer_advantages(self, batch: Batch) -> jax.Array:
        """Reward advantages of one task's D_test, baseline refit on D_test, normalized per task."""
        advantages = self.baseline_advantages(batch.transitions, batch.rewards)
        if self.config.normalize_outer_advantages:
            advantages = normalize_advantages(advantages, batch.valid)
        return advantages

    def adapted_surrogate(self, adapted: Params, test: Batch, test_advantages: jax.Array) -> jax.Array:
        """PPO surrogate of one task's D_test under its adapted parameters theta_i."""
        log_probs = self.policy.log_prob(adapted, test.transitions.observations, test.transitions.actions)
        return ppo_clipped_surrogate(log_probs, test.log_probs, test_advantages, test.valid, self.config.ppo_clip)

    def task_outer_loss(self, params: Params, train: Batch, test: Batch, test_advantages: jax.Array) -> jax.Array:
        """The outer loss of one task, a scalar: adapt on `train`, then the PPO surrogate on `test`
        (both `[K, H, ...]`) with `test_advantages` `[K, H]`."""
        return self.adapted_surrogate(self.adapt(params, train), test, test_advantages)

    def outer_loss(self, params: Params, train: Batch, test: Batch, test_advantages: jax.Array) -> jax.Array:
        """Mean over tasks of the PPO surrogate on D_test; data carry a leading task axis."""
        losses = jax.vmap(self.task_outer_loss, in_axes=(None, 0, 0, 0))(params, train, test, test_advantages)
        return jnp.mean(losses)

    def apply_gradients(self, params, opt_state, grads):
        """One Adam step (after clipping the global norm if configured): `(params, opt_state)`."""
        updates, opt_state = self.optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    def update(self, params, opt_state, train: Batch, test: Batch, test_advantages, key):
        """PPO epochs x minibatches (over tasks) of Adam steps on the outer loss (norml.learner.ppo_epochs)."""
        return ppo_epochs.update(self, params, opt_state, train, test, test_advantages, key)

    @property
    def single_outer_step(self) -> bool:
        """One full-batch step per iteration (the reference): the sampling pass can be reused."""
        return self.config.ppo_epochs == 1 and self.config.ppo_minibatches == 1

    # ------------------------------------------------------------------ one meta-iteration
    def make_policy(self, theta: Params) -> Policy:
        """pi_theta as the rollouts' callable act(observation, noise) -> (action, log_prob)."""
        return partial(self.policy.act_with_noise, theta)

    def sample(
        self,
        params: Params,
        tasks: Task,
        key: jax.Array,
        *,
        per_task_params: bool,
        num_rollouts: int | None = None,
        deterministic: bool = False,
    ) -> Batch:
        """`num_rollouts` (default rollouts_per_task) episodes per task: [M, K, H, ...].

        `per_task_params=True`: `params` are per-task policies (a leading task axis, the
        adapted theta_i); False: the one policy `params` (the meta-policy theta) explores all.
        """
        c = self.config
        k = num_rollouts or c.rollouts_per_task
        if self.task_axis is not None:  # the keys the whole batch of tasks would give this device's tasks
            key = task_axis.local_keys(key, jax.tree_util.tree_leaves(tasks)[0].shape[0], self.task_axis)
        return rollout_tasks(
            self.env,
            self.make_policy,
            params,
            tasks,
            key,
            k,
            c.horizon,
            per_task_params=per_task_params,
            deterministic=deterministic,
        )

    def adapt_tasks(self, params: Params, train: Batch) -> Params:
        """theta_i of every task from its D_train `[M, K, H, ...]`: the policy pytree with a leading
        task axis `[M, ...]` on every leaf."""
        return jax.vmap(self.adapt, in_axes=(None, 0))(params, train)

    def evaluate(
        self,
        params: Params,
        tasks: Task,
        key: jax.Array,
        adapt_rollouts: int | None = None,
        score_episodes: int | None = None,
        adapt_steps: int = 1,
        deterministic: bool = False,
        offset_only: bool = False,
    ) -> dict[str, jax.Array]:
        """Episode returns [M, E] of the meta-policy, of the policies adapted from K of its rollouts
        and, with `offset_only` for an algorithm with an offset, of theta + offset without the
        inner step ("offset_returns": how much of the adaptation is task-specific).

        K = `adapt_rollouts` rollouts of the meta-policy per task feed the inner step; E =
        `score_episodes` episodes score each policy (both default to rollouts_per_task, and then
        the scored meta-policy episodes are the adaptation data, as in training). With
        `adapt_steps` > 1 the adaptation chains: each further step samples K rollouts with the
        current adapted policy and takes one more inner step (without the offset).
        `deterministic` scores policies by their mean actions; adaptation data stay stochastic.
        """
        k = adapt_rollouts or self.config.rollouts_per_task
        e = score_episodes or self.config.rollouts_per_task
        keys = jax.random.split(key, 3)
        theta = params["policy"]
        tasks = self.local_tasks(tasks)
        pre = self.sample(theta, tasks, keys[0], per_task_params=False, num_rollouts=e, deterministic=deterministic)
        reuse = k == e and not deterministic
        data = pre if reuse else self.sample(theta, tasks, keys[1], per_task_params=False, num_rollouts=k)
        adapted = self.adapt_tasks(params, data)
        for step in range(1, adapt_steps):
            step_key = jax.random.fold_in(keys[1], step)
            data = self.sample(adapted, tasks, step_key, per_task_params=True, num_rollouts=k)
            adapted = jax.vmap(lambda a, b: self.adapt({**params, "policy": a}, b, with_offset=False))(adapted, data)
        post = self.sample(adapted, tasks, keys[2], per_task_params=True, num_rollouts=e, deterministic=deterministic)
        out = {"pre_returns": episode_returns(pre), "post_returns": episode_returns(post)}
        if offset_only and self.algorithm.offset:  # theta + offset alone, with the post episodes' noise
            shifted = tree_map(jnp.add, theta, params["offset"])
            offset = self.sample(
                shifted, tasks, keys[2], per_task_params=False, num_rollouts=e, deterministic=deterministic
            )
            out["offset_returns"] = episode_returns(offset)
        return {name: task_axis.gather(returns, self.task_axis) for name, returns in out.items()}

    def cross_task(
        self,
        params: Params,
        tasks: Task,
        data_key: jax.Array,
        score_key: jax.Array,
        adapt_rollouts: int | None = None,
        score_episodes: int | None = None,
        deterministic: bool = False,
    ) -> dict[str, jax.Array]:
        """Episode returns of the policy adapted on task i and acting on task j, for all i, j.

        Task i's K = `adapt_rollouts` rollouts of the meta-policy feed one inner step (for NoRML
        reward-free: (s, a, s') only); the policy adapted on i is then scored over E =
        `score_episodes` episodes on every task j. Returns "cross" [M_i, M_j, E], "pre" [M, E]
        (the meta-policy on j) and, for an algorithm with an offset, "offset" [M, E] (theta +
        offset on j), "standing" [M, E] (the zero action on j: what doing nothing earns).
        `data_key` draws the adaptation data; every policy is scored on task j with `score_key`
        (common random numbers), so the rows differ by what adaptation did alone: for DR every
        row is the same. Not sharded over a task axis.
        """
        k = adapt_rollouts or self.config.rollouts_per_task
        e = score_episodes or self.config.rollouts_per_task
        theta = params["policy"]
        data = self.sample(theta, tasks, data_key, per_task_params=False, num_rollouts=k)
        adapted = self.adapt_tasks(params, data)

        def score(make_policy, policy_params):
            batch = rollout_tasks(
                self.env,
                make_policy,
                policy_params,
                tasks,
                score_key,
                e,
                self.config.horizon,
                per_task_params=False,
                deterministic=deterministic,
            )
            return episode_returns(batch)

        out = {
            "cross": jax.lax.map(lambda a: score(self.make_policy, a), adapted),
            "pre": score(self.make_policy, theta),
            "standing": score(_zero_policy(self.env.action_size), None),
        }
        if self.algorithm.offset:
            out["offset"] = score(self.make_policy, tree_map(jnp.add, theta, params["offset"]))
        return out

    def iteration(self, state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """Sample D_train with theta, adapt per task, sample D_test with theta_i, update."""
        if self.hyperparams is None:  # beta and a fixed alpha come in with the state, traced
            return self.bind(state.hyperparams).iteration(state)
        key, task_key, train_key, test_key, update_key = jax.random.split(state.key, 5)
        params = state.params
        tasks = self.local_tasks(self.env.sample_tasks(task_key, self.config.num_tasks))
        train = self.sample(params["policy"], tasks, train_key, per_task_params=False)
        # theta_i for sampling D_test; its VJP is the second-order path of the outer gradient
        adapted, adapt_vjp = jax.vjp(lambda p: self.adapt_tasks(p, train), params)
        test = self.sample(adapted, tasks, test_key, per_task_params=True)
        test_advantages = jax.vmap(self.outer_advantages)(test)
        if self.single_outer_step:
            # same gradient as jax.grad(self.outer_loss), without recomputing the inner step
            def surrogate(a):
                return jnp.mean(jax.vmap(self.adapted_surrogate)(a, test, test_advantages))

            loss, adapted_grads = jax.value_and_grad(surrogate)(adapted)
            (grads,) = adapt_vjp(adapted_grads)
            loss, grads = self.task_mean((loss, grads))
            new_params, opt_state = self.apply_gradients(params, state.opt_state, grads)
            stats = {"outer_loss": loss, "grad_norm": optax.tree.norm(grads)}
        else:
            new_params, opt_state, stats = self.update(
                params, state.opt_state, train, test, test_advantages, update_key
            )
        metrics = {
            "pre_return": self.task_mean(jnp.mean(episode_returns(train))),
            "post_return": self.task_mean(jnp.mean(episode_returns(test))),
            "env_steps": task_axis.total(jnp.sum(train.valid) + jnp.sum(test.valid), self.task_axis),
            **stats,
            **self.parameter_summaries(params),
        }
        # the host stops training at the first iteration where this is false (training.train)
        metrics["parameters_finite"] = jnp.all(
            jnp.stack([jnp.all(jnp.isfinite(p)) for p in jax.tree_util.tree_leaves(new_params)])
        )
        return TrainState(new_params, opt_state, key, state.iteration + 1, state.hyperparams), metrics

    def parameter_summaries(self, params: Params) -> dict[str, jax.Array]:
        """Scalars for the metrics: the mean `log_std`, `inner_lr_norm` and (with an offset) `offset_norm`."""
        out = {
            "log_std": jnp.mean(params["policy"]["log_std"]),
            "inner_lr_norm": optax.tree.norm(self.inner_lr(params)),
        }
        if "offset" in params:
            out["offset_norm"] = optax.tree.norm(params["offset"])
        return out
