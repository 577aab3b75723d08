"""The meta-learner: one implementation of DR, MAML, MAML+offset, MAML+LAF and NoRML.

Meta-parameters (a dict pytree, only trainable entries):
  policy     theta = (theta_mu, theta_sigma): the exploring meta-policy
  offset     theta_offset, same structure as theta (algorithms with an offset)
  inner_lr   alpha: a scalar or, for Meta-SGD, one tensor per policy tensor (when learned)
  advantage  psi: the learned advantage network A_psi (algorithms with a learned advantage)

Inner step, once per task (paper eq. 13):
  theta_i = theta + theta_offset - alpha * grad_theta L_inner(theta, D_train_i)
Outer step: PPO's clipped surrogate on D_test_i (sampled by theta_i) with reward advantages,
differentiated through theta_i into theta, theta_offset, alpha and psi, then Adam. With
`presampling_weight` > 0 the first step's gradient also carries the pre-update sampling term
(E-MAML): theta samples D_train_i, and D_train_i sets theta_i, so the score of D_train_i under
theta, weighted by task i's adapted return, is part of the meta-gradient.

One meta-iteration (`iteration`) is the paper's Algorithm 3 in four phases, in order:
`sample_train` (theta explores every task), `adapt_tasks_with_vjp` (theta_i per task, and the
VJP that carries the outer gradient back through it), `sample_test` (theta_i on its task) and
`outer_update` (PPO epochs x minibatches of Adam steps, or one full-batch step through that
VJP). Hyperparameters (beta, alpha, the initial log-std, the schedule's length: `Hyperparams`)
come in as data with the state; everything else the programs depend on is the learner's `spec`.

Every per-task function works on arrays with a leading task axis through `vmap`, so that axis
is the one to shard across devices: inside a `shard_map` over the mesh axis `task_axis`, each
device samples and adapts its slice of the tasks (with the keys the whole batch would give
them) and the means over tasks become `pmean`s (norml.parallel). Observations stay physical throughout: the networks
normalize them themselves (their `preprocess`), and only the reward baseline's features are
normalized here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import optax

from norml import envs
from norml.algorithms import Algorithm, get_algorithm
from norml.config import TrainConfig
from norml.envs.base import Env, Task
from norml.envs.single_task import SingleTaskEnv
from norml.learner import task_axis
from norml.learner.advantages import normalize_advantages, reward_advantages
from norml.learner.losses import inner_surrogate, masked_mean, ppo_clipped_surrogate
from norml.learner.policy_gradient import policy_gradient
from norml.learner.spec import Hyperparams, LearnerSpec
from norml.learner.state import NormalizeObservation, TrainState
from norml.networks import AdvantageNetwork, GaussianPolicy, Params
from norml.rollouts import Batch, Policy, Transitions, episode_returns, rollout_tasks

tree_map = jax.tree_util.tree_map


def linear_decay(initial: jax.Array, steps: jax.Array) -> optax.Schedule:
    """count -> initial * (1 - min(count, steps) / steps): `optax.linear_schedule(initial, 0,
    steps)` with `steps` (an int32 scalar) traced, so the training's length is data and not a
    constant of the compiled program. Equal to optax's bit for bit."""

    def schedule(count: jax.Array) -> jax.Array:
        return initial * (1 - jnp.clip(count, 0, steps) / steps)

    return schedule


PhaseRunner = Callable[..., Any]
"""`run(name, phase, *args) -> phase(*args)`: how `MetaLearner.iteration` calls each phase (the
profiler's runner compiles and times them one by one)."""


def call_phase(name: str, phase: Callable, *args):
    """The plain PhaseRunner: `phase(*args)` (inside the one compiled iteration)."""
    del name
    return phase(*args)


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

    Build it with `MetaLearner.from_config(config)` (or `from_spec`). It holds no hyperparameter
    values: the methods that need one take `hyper: Hyperparams`, so the learner, equal and
    hashing equal for every config with the same spec, is the key compiled programs are kept
    under. Its per-task methods take one task's arrays `[K, H, ...]`; `sample`, `adapt_tasks`,
    `outer_loss`, `evaluate` and `iteration` take a leading task axis `[M, ...]`.
    """

    spec: LearnerSpec
    env: Env
    algorithm: Algorithm
    policy: GaussianPolicy
    advantage_net: AdvantageNetwork | None
    task_axis: str | None = None  # the mesh axis the tasks are sharded over (inside shard_map), or None

    @classmethod
    def from_config(cls, config: TrainConfig, env: Env | None = None) -> MetaLearner:
        """The learner of `config`'s spec (`LearnerSpec.from_config`), on `env` if given."""
        return cls.from_spec(LearnerSpec.from_config(config), env)

    @classmethod
    def from_spec(cls, spec: LearnerSpec, env: Env | None = None) -> MetaLearner:
        """The learner of `spec`, on `env` if given (else the registered `spec.env`)."""
        env = env if env is not None else envs.make(spec.env, **spec.env_options)
        if spec.single_task >= 0:  # an oracle: one held-out task as the whole distribution
            env = SingleTaskEnv(env, spec.single_task, spec.eval_tasks)
        algorithm = get_algorithm(spec.algo)
        preprocess = NormalizeObservation(env)  # the networks see normalized observations
        policy = GaussianPolicy(
            env.observation_size,
            env.action_size,
            hidden=spec.policy_hidden,
            activation=spec.policy_activation,
            shared_log_std=spec.shared_log_std,
            init_std=spec.init_std,
            mean_squash=spec.policy_mean_squash,
            preprocess=preprocess,
        )
        advantage_net = None
        if algorithm.learned_advantage:
            advantage_net = AdvantageNetwork(
                env.observation_size,
                env.action_size,
                hidden=spec.advantage_hidden,
                activation=spec.advantage_activation,
                inputs=spec.advantage_inputs,
                init_std=spec.init_std,
                preprocess=preprocess,
            )
        return cls(spec, env, algorithm, policy, advantage_net)

    # ------------------------------------------------------------------ parameters
    def init_params(self, key: jax.Array, hyper: Hyperparams) -> Params:
        """The initial meta-parameters: a dict with `policy` (log-stds `hyper.log_std_init`) and,
        as the algorithm has them, `offset` (zeros like the policy), `inner_lr` (`hyper`'s alpha,
        a scalar or a pytree like the policy) and `advantage`."""
        policy_key, advantage_key = jax.random.split(key)
        theta = self.policy.init(policy_key, hyper.log_std_init)
        params = {"policy": theta}
        if self.algorithm.offset:
            params["offset"] = tree_map(jnp.zeros_like, theta)
        alpha = hyper.inner_lr_init
        if self.algorithm.adapts and self.spec.inner_lr_type == "scalar":
            params["inner_lr"] = jnp.asarray(alpha, jnp.result_type(float))
        elif self.algorithm.adapts and self.spec.inner_lr_type == "per_parameter":
            params["inner_lr"] = tree_map(lambda p: jnp.full_like(p, alpha), theta)
        if self.advantage_net is not None:
            params["advantage"] = self.advantage_net.init(advantage_key)
        return params

    def optimizer(self, hyper: Hyperparams) -> optax.GradientTransformation:
        """Adam at rate beta = `hyper.outer_lr` (linearly decayed to 0 over every step of the
        `hyper.iterations`, if so configured), after clipping the global norm if configured."""
        c = self.spec
        beta = hyper.outer_lr
        steps = hyper.iterations * (c.ppo_epochs * c.ppo_minibatches)
        lr = linear_decay(beta, steps) if c.lr_schedule == "linear" else beta
        adam = optax.adam(lr, b1=c.adam_b1, b2=c.adam_b2, eps=c.adam_eps)
        return optax.chain(optax.clip_by_global_norm(c.max_grad_norm), adam) if c.max_grad_norm > 0 else adam

    def init(self, key: jax.Array, hyper: Hyperparams) -> TrainState:
        """The TrainState of iteration 0: `init_params`, Adam's state, the run's key and `hyper`."""
        init_key, run_key = jax.random.split(key)
        params = self.init_params(init_key, hyper)
        zero = jnp.zeros((), jnp.int32)
        return TrainState(params, self.optimizer(hyper).init(params), run_key, zero, hyper)

    def inner_lr(self, params: Params, hyper: Hyperparams):
        """alpha: the learned one in `params` (a scalar or, Meta-SGD, a pytree shaped like the
        policy), else the fixed `hyper.inner_lr_init` (0 for an algorithm that does not adapt)."""
        if "inner_lr" in params:
            return params["inner_lr"]
        return hyper.inner_lr_init if self.algorithm.adapts else jnp.zeros(())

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
        return inner_surrogate(log_probs, advantages, valid, self.spec.inner_surrogate)

    def _inner_step(
        self,
        params: Params,
        hyper: Hyperparams,
        transitions: Transitions,
        reward_advantages: jax.Array | None,
        with_offset: bool = True,
    ) -> Params:
        theta = params["policy"]
        t = transitions
        data = (t.observations, t.actions, t.next_observations, t.valid, reward_advantages)
        grads = policy_gradient(self._inner_loss, theta, params.get("advantage"), data)
        if self.spec.first_order:
            grads = jax.lax.stop_gradient(grads)
        alpha = self.inner_lr(params, hyper)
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

    def adapt_without_rewards(
        self, params: Params, hyper: Hyperparams, transitions: Transitions, with_offset: bool = True
    ) -> Params:
        """NoRML's inner step for one task: sees (s, a, s') only; rewards cannot reach it."""
        assert self.algorithm.learned_advantage
        return self._inner_step(params, hyper, transitions, None, with_offset)

    def adapt_with_rewards(
        self, params: Params, hyper: Hyperparams, transitions: Transitions, rewards: jax.Array, with_offset: bool = True
    ) -> Params:
        """MAML's inner step for one task: reward advantages from the per-task baseline."""
        assert self.algorithm.needs_rewards_to_adapt
        advantages = self.baseline_advantages(transitions, rewards)
        if self.spec.normalize_inner_advantages:
            advantages = normalize_advantages(advantages, transitions.valid)
        return self._inner_step(params, hyper, transitions, advantages, with_offset)

    def adapt(self, params: Params, hyper: Hyperparams, batch: Batch, with_offset: bool = True) -> Params:
        """theta_i for one task from its D_train (shape [K, H, ...]); `hyper` gives a fixed alpha.

        `with_offset=False` for the later steps of a chained adaptation: the offset belongs to
        the first step from the meta-policy only.
        """
        if not self.algorithm.adapts:
            return params["policy"]
        if self.algorithm.learned_advantage:
            return self.adapt_without_rewards(params, hyper, batch.transitions, with_offset)
        return self.adapt_with_rewards(params, hyper, batch.transitions, batch.rewards, with_offset)

    def baseline_advantages(self, transitions: Transitions, rewards: jax.Array) -> jax.Array:
        """Returns-to-go minus the linear feature baseline fit on this batch, [K, H] for one task.

        The one consumer of normalized observations outside the networks: the baseline's
        features are polynomials of the normalized observations.
        """
        c = self.spec
        x = self.env.normalize_observation(transitions.observations)
        return reward_advantages(
            x, rewards, transitions.valid, c.discount, c.horizon, c.baseline_ridge, c.whiten_baseline_targets
        )

    # ------------------------------------------------------------------ outer step
    def outer_advantages(self, batch: Batch) -> jax.Array:
        """Reward advantages of one task's D_test, baseline refit on D_test, normalized per task."""
        advantages = self.baseline_advantages(batch.transitions, batch.rewards)
        if self.spec.normalize_outer_advantages:
            advantages = normalize_advantages(advantages, batch.valid)
        return advantages

    def adapted_surrogate(self, adapted: Params, test: Batch, test_advantages: jax.Array) -> jax.Array:
        """PPO surrogate of one task's D_test under its adapted parameters theta_i."""
        log_probs = self.policy.log_prob(adapted, test.transitions.observations, test.transitions.actions)
        return ppo_clipped_surrogate(log_probs, test.log_probs, test_advantages, test.valid, self.spec.ppo_clip)

    def task_outer_loss(
        self, params: Params, hyper: Hyperparams, train: Batch, test: Batch, test_advantages: jax.Array
    ) -> jax.Array:
        """The outer loss of one task, a scalar: adapt on `train`, then the PPO surrogate on `test`
        (both `[K, H, ...]`) with `test_advantages` `[K, H]`."""
        return self.adapted_surrogate(self.adapt(params, hyper, train), test, test_advantages)

    def outer_loss(
        self, params: Params, hyper: Hyperparams, train: Batch, test: Batch, test_advantages: jax.Array
    ) -> jax.Array:
        """Mean over tasks of the PPO surrogate on D_test; data carry a leading task axis."""
        losses = jax.vmap(self.task_outer_loss, in_axes=(None, None, 0, 0, 0))(
            params, hyper, train, test, test_advantages
        )
        return jnp.mean(losses)

    def presampling_surrogate(self, params: Params, train: Batch, test: Batch) -> jax.Array:
        """-w mean_i A_i mean_t log pi_theta(a_t | s_t) over D_train_i, a scalar (w: presampling_weight).

        The outer gradient's pre-update sampling term, which the reference leaves out: E_{D_train ~
        pi_theta}[J(theta_i)] depends on theta through D_train too, and its gradient is
        E[J(theta_i) grad log p_theta(D_train)]. A_i is task i's mean return on D_test less the
        mean of the other tasks' (a baseline that D_train_i does not change), over the tasks'
        standard deviation: one advantage for all of D_train_i. `train` and `test` carry a
        leading task axis `[M, K, H, ...]`; the means run over all M tasks (across shards too).
        """
        returns = jax.lax.stop_gradient(jnp.mean(episode_returns(test), axis=-1))  # [M]
        tasks = self.spec.num_tasks
        mean = self.task_mean(jnp.mean(returns))
        std = jnp.sqrt(jnp.maximum(self.task_mean(jnp.mean(returns**2)) - mean**2, 0.0))
        # R_i less the other tasks' mean is M / (M - 1) (R_i - mean); one task has no baseline
        leave_one_out = tasks / (tasks - 1) if tasks > 1 else 0.0
        advantages = leave_one_out * (returns - mean) / (std + 1e-8)
        t = train.transitions
        log_probs = jax.vmap(self.policy.log_prob, in_axes=(None, 0, 0))(params["policy"], t.observations, t.actions)
        scores = jax.vmap(masked_mean)(log_probs, t.valid)  # [M]
        return -self.spec.presampling_weight * jnp.mean(advantages * scores)

    def apply_gradients(self, params: Params, hyper: Hyperparams, opt_state, grads: Params):
        """One Adam step at `hyper`'s rate (after clipping the global norm if configured):
        `(params, opt_state)`."""
        updates, opt_state = self.optimizer(hyper).update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    @property
    def single_outer_step(self) -> bool:
        """One full-batch step per iteration (the reference): the sampling pass can be reused."""
        return self.spec.ppo_epochs == 1 and self.spec.ppo_minibatches == 1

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
        c = self.spec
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

    def adapt_tasks(self, params: Params, hyper: Hyperparams, train: Batch) -> Params:
        """theta_i of every task from its D_train `[M, K, H, ...]`: the policy pytree with a leading
        task axis `[M, ...]` on every leaf."""
        return jax.vmap(self.adapt, in_axes=(None, None, 0))(params, hyper, train)

    def evaluate(
        self,
        params: Params,
        hyper: Hyperparams,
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
        k = adapt_rollouts or self.spec.rollouts_per_task
        e = score_episodes or self.spec.rollouts_per_task
        keys = jax.random.split(key, 3)
        theta = params["policy"]
        tasks = self.local_tasks(tasks)
        pre = self.sample(theta, tasks, keys[0], per_task_params=False, num_rollouts=e, deterministic=deterministic)
        reuse = k == e and not deterministic
        data = pre if reuse else self.sample(theta, tasks, keys[1], per_task_params=False, num_rollouts=k)
        adapted = self.adapt_tasks(params, hyper, data)
        for step in range(1, adapt_steps):
            step_key = jax.random.fold_in(keys[1], step)
            data = self.sample(adapted, tasks, step_key, per_task_params=True, num_rollouts=k)
            adapted = jax.vmap(lambda a, b: self.adapt({**params, "policy": a}, hyper, b, with_offset=False))(
                adapted, data
            )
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
        hyper: Hyperparams,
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
        k = adapt_rollouts or self.spec.rollouts_per_task
        e = score_episodes or self.spec.rollouts_per_task
        theta = params["policy"]
        data = self.sample(theta, tasks, data_key, per_task_params=False, num_rollouts=k)
        adapted = self.adapt_tasks(params, hyper, data)

        def score(make_policy, policy_params):
            batch = rollout_tasks(
                self.env,
                make_policy,
                policy_params,
                tasks,
                score_key,
                e,
                self.spec.horizon,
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

    # ------------------------------------------------------------------ the phases of an iteration
    def sample_train(self, params: Params, tasks: Task, key: jax.Array) -> Batch:
        """D_train `[M, K, H, ...]`: the meta-policy theta (without the offset) explores every task."""
        return self.sample(params["policy"], tasks, key, per_task_params=False)

    def adapt_tasks_with_vjp(self, params: Params, hyper: Hyperparams, train: Batch) -> tuple[Params, Callable]:
        """theta_i of every task (`adapt_tasks`, `[M, ...]` leaves) and the VJP of that map from the
        meta-parameters: the second-order path of the outer gradient."""
        return jax.vjp(lambda p: self.adapt_tasks(p, hyper, train), params)

    def sample_test(self, adapted: Params, tasks: Task, key: jax.Array) -> Batch:
        """D_test `[M, K, H, ...]`: each task's adapted policy theta_i on its task."""
        return self.sample(adapted, tasks, key, per_task_params=True)

    def outer_update(
        self,
        params: Params,
        hyper: Hyperparams,
        opt_state,
        train: Batch,
        test: Batch,
        adapted: Params,
        adapt_vjp: Callable,
        key: jax.Array,
    ) -> tuple[Params, Any, dict[str, jax.Array]]:
        """PPO's clipped surrogate on D_test with reward advantages, `ppo_epochs` passes over
        `ppo_minibatches` random task subsets, one Adam step each.

        Data carry a leading task axis `[M, ...]`; `adapted` and `adapt_vjp` are
        `adapt_tasks_with_vjp`'s. With `presampling_weight` > 0 the first step adds the
        pre-update sampling term (`presampling_surrogate`), at theta, the parameters that sampled
        D_train. Returns (params, opt_state, stats), with the outer loss and gradient norm of the
        first step (those of the parameters the iteration started from).
        """
        test_advantages = jax.vmap(self.outer_advantages)(test)
        presampling = self.spec.presampling_weight > 0
        if presampling:
            pre_loss, pre_grads = jax.value_and_grad(self.presampling_surrogate)(params, train, test)
            pre_loss, pre_grads = self.task_mean((pre_loss, pre_grads))
        if self.single_outer_step:
            # one full-batch step: jax.grad(self.outer_loss) through the sampling pass's VJP,
            # without recomputing the inner step
            def surrogate(a):
                return jnp.mean(jax.vmap(self.adapted_surrogate)(a, test, test_advantages))

            loss, adapted_grads = jax.value_and_grad(surrogate)(adapted)
            (grads,) = adapt_vjp(adapted_grads)
            loss, grads = self.task_mean((loss, grads))
            if presampling:
                loss, grads = loss + pre_loss, tree_map(jnp.add, grads, pre_grads)
            params, opt_state = self.apply_gradients(params, hyper, opt_state, grads)
            return params, opt_state, {"outer_loss": loss, "grad_norm": optax.tree.norm(grads)}

        c = self.spec
        size = c.num_tasks // c.ppo_minibatches

        def minibatch_step(carry, indices):
            params, opt_state, first = carry
            if self.task_axis is not None:
                loss, grads = self._sharded_minibatch_gradient(params, hyper, train, test, test_advantages, indices)
            else:
                data = (train, test, test_advantages)
                if c.ppo_minibatches > 1:
                    data = tree_map(lambda a: a[indices], data)
                loss, grads = jax.value_and_grad(self.outer_loss)(params, hyper, *data)
            if presampling:
                loss = loss + jnp.where(first, pre_loss, 0.0)
                grads = tree_map(lambda g, p: g + jnp.where(first, p, 0.0), grads, pre_grads)
            step = self.apply_gradients(params, hyper, opt_state, grads)
            return (*step, jnp.zeros_like(first)), (loss, optax.tree.norm(grads))

        def epoch(carry, key):
            order = jax.random.permutation(key, c.num_tasks) if c.ppo_minibatches > 1 else jnp.arange(c.num_tasks)
            return jax.lax.scan(minibatch_step, carry, order.reshape(c.ppo_minibatches, size))

        (params, opt_state, _), (losses, grad_norms) = jax.lax.scan(
            epoch, (params, opt_state, jnp.asarray(True)), jax.random.split(key, c.ppo_epochs)
        )
        return params, opt_state, {"outer_loss": losses[0, 0], "grad_norm": grad_norms[0, 0]}

    def _sharded_minibatch_gradient(
        self, params: Params, hyper: Hyperparams, train: Batch, test: Batch, test_advantages, indices
    ):
        """The outer loss and gradient of the minibatch `indices` (global task indices) when sharded.

        Each device weighs its own tasks by membership in the minibatch; psum adds the shards.
        """
        assert self.task_axis is not None
        local = jax.tree_util.tree_leaves(test_advantages)[0].shape[0]
        weights = task_axis.membership(indices, local, self.task_axis)

        def loss(p):
            losses = jax.vmap(self.task_outer_loss, in_axes=(None, None, 0, 0, 0))(
                p, hyper, train, test, test_advantages
            )
            return jnp.sum(jnp.where(weights, losses, 0.0)) / indices.shape[0]

        value, grads = jax.value_and_grad(loss)(params)
        return task_axis.total((value, grads), self.task_axis)

    # ------------------------------------------------------------------ one meta-iteration
    def iteration(self, state: TrainState, run: PhaseRunner = call_phase) -> tuple[TrainState, dict[str, jax.Array]]:
        """One meta-iteration (the paper's Algorithm 3) on a state without a seed axis.

        Samples M tasks, then runs the phases `sample_train`, `adapt_tasks_with_vjp`,
        `sample_test` and `outer_update`, each through `run(name, phase, *args)`. Returns the
        next state and the iteration's scalar metrics (returns, env steps, outer loss, gradient
        norm, parameter summaries, `parameters_finite`).
        """
        key, task_key, train_key, test_key, update_key = jax.random.split(state.key, 5)
        params, hyper = state.params, state.hyperparams
        tasks = self.local_tasks(self.env.sample_tasks(task_key, self.spec.num_tasks))
        train = run("sample_train", self.sample_train, params, tasks, train_key)
        adapted, adapt_vjp = run("adapt_tasks_with_vjp", self.adapt_tasks_with_vjp, params, hyper, train)
        test = run("sample_test", self.sample_test, adapted, tasks, test_key)
        update = (params, hyper, state.opt_state, train, test, adapted, adapt_vjp, update_key)
        new_params, opt_state, stats = run("outer_update", self.outer_update, *update)
        metrics = {
            "pre_return": self.task_mean(jnp.mean(episode_returns(train))),
            "post_return": self.task_mean(jnp.mean(episode_returns(test))),
            "env_steps": task_axis.total(jnp.sum(train.valid) + jnp.sum(test.valid), self.task_axis),
            **stats,
            **self.parameter_summaries(params, hyper),
        }
        # the host stops training at the first iteration where this is false (training.train)
        metrics["parameters_finite"] = jnp.all(
            jnp.stack([jnp.all(jnp.isfinite(p)) for p in jax.tree_util.tree_leaves(new_params)])
        )
        return TrainState(new_params, opt_state, key, state.iteration + 1, hyper), metrics

    def parameter_summaries(self, params: Params, hyper: Hyperparams) -> dict[str, jax.Array]:
        """Scalars for the metrics: the mean `log_std`, `inner_lr_norm` and (with an offset) `offset_norm`."""
        out = {
            "log_std": jnp.mean(params["policy"]["log_std"]),
            "inner_lr_norm": optax.tree.norm(self.inner_lr(params, hyper)),
        }
        if "offset" in params:
            out["offset_norm"] = optax.tree.norm(params["offset"])
        return out
