"""The meta-learner: the meta-gradient against finite differences, and the algorithms' contracts."""

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from norml.learner import Hyperparams, MetaLearner

tree_map = jax.tree_util.tree_map


TINY = dict(num_tasks=2, rollouts_per_task=3, horizon=4, policy_hidden=(4,), advantage_hidden=(3,), iterations=5)


@pytest.fixture
def tiny_learner(small_config):
    """tiny_learner(algo, **fields): (a MetaLearner, its Hyperparams) of a tiny point-shaped config."""

    def make(algo, **overrides):
        inner_lr = {} if algo == "dr" else {"inner_lr_init": 0.3}
        config = small_config(TINY, inner_lr, algo=algo, **overrides)
        return MetaLearner.from_config(config), Hyperparams.from_config(config)

    return make


def sampled_problem(learner, hyper, seed=0):
    """Meta-params (with non-trivial offset and inner lrs) and fixed D_train, D_test, advantages."""
    key = jax.random.key(seed)
    params = learner.init_params(key, hyper)

    def perturb(p, k):
        return p + 0.1 * jax.random.normal(k, p.shape, p.dtype)

    leaves, treedef = jax.tree_util.tree_flatten(params)
    params = jax.tree_util.tree_unflatten(
        treedef, [perturb(p, k) for p, k in zip(leaves, jax.random.split(key, len(leaves)), strict=True)]
    )
    tasks = learner.env.sample_tasks(jax.random.key(seed + 1), learner.spec.num_tasks)
    sample = jax.jit(learner.sample, static_argnames="per_task_params")
    train = sample(params["policy"], tasks, jax.random.key(seed + 2), per_task_params=False)
    adapted = jax.jit(learner.adapt_tasks)(params, hyper, train)
    test = sample(adapted, tasks, jax.random.key(seed + 3), per_task_params=True)
    # old log-probs a little off the current ones, so the PPO ratio is not exactly 1
    test = test._replace(log_probs=test.log_probs + 0.05 * jax.random.normal(jax.random.key(9), test.log_probs.shape))
    advantages = jax.vmap(learner.outer_advantages)(test)
    return params, train, test, advantages


@pytest.mark.slow
@pytest.mark.parametrize(
    "algo, inner_lr_type, surrogate",
    [
        ("norml", "per_parameter", "logprob"),
        ("norml", "scalar", "ratio"),
        ("maml", "per_parameter", "ratio"),
        ("maml-laf", "fixed", "logprob"),
        ("maml-offset", "scalar", "logprob"),
    ],
)
def test_meta_gradient_matches_central_finite_differences(algo, inner_lr_type, surrogate, tiny_learner):
    with jax.enable_x64(True):
        learner, hyper = tiny_learner(algo, inner_lr_type=inner_lr_type, inner_surrogate=surrogate)
        params, train, test, advantages = sampled_problem(learner, hyper)
        loss = jax.jit(lambda p: learner.outer_loss(p, hyper, train, test, advantages))
        grads = jax.jit(jax.grad(loss))(params)
        groups = {"policy", "offset", "inner_lr", "advantage"} & set(params)
        expected_groups = {"policy"} | ({"offset"} if learner.algorithm.offset else set())
        expected_groups |= {"inner_lr"} if inner_lr_type != "fixed" else set()
        expected_groups |= {"advantage"} if learner.algorithm.learned_advantage else set()
        assert groups == expected_groups
        eps = 1e-6
        # the ratio form's extra DiCE-like Hessian term is not the derivative of the loss value in
        # theta (see test_ratio_surrogate_hessian_is_the_importance_weighted_one); other groups are
        checked = groups - {"policy"} if surrogate == "ratio" else groups
        for group in sorted(checked):
            for trial in range(2):
                key = jax.random.key(100 + trial)
                leaves, treedef = jax.tree_util.tree_flatten(params[group])
                direction = jax.tree_util.tree_unflatten(
                    treedef,
                    [
                        jax.random.normal(k, leaf.shape, leaf.dtype)
                        for k, leaf in zip(jax.random.split(key, len(leaves)), leaves, strict=True)
                    ],
                )

                def shifted(s, group=group, direction=direction):
                    return {**params, group: tree_map(lambda p, u: p + s * u, params[group], direction)}

                numeric = (loss(shifted(eps)) - loss(shifted(-eps))) / (2 * eps)
                analytic = sum(
                    jnp.vdot(g, d)
                    for g, d in zip(
                        jax.tree_util.tree_leaves(grads[group]), jax.tree_util.tree_leaves(direction), strict=True
                    )
                )
                assert abs(float(analytic)) > 1e-8, f"{group}: no gradient"
                np.testing.assert_allclose(analytic, numeric, rtol=1e-5, atol=1e-9, err_msg=group)


@pytest.mark.slow
def test_ratio_surrogate_hessian_is_the_importance_weighted_one():
    """Form "ratio" differentiates like -mean(A pi_theta / pi_theta0) with theta0 held at theta."""
    from norml.learner.losses import inner_surrogate
    from norml.networks import GaussianPolicy

    with jax.enable_x64(True):
        policy = GaussianPolicy(2, 2, hidden=(3,))
        theta0 = policy.init(jax.random.key(0), -0.5)
        x = jax.random.normal(jax.random.key(1), (20, 2))
        a = jax.random.normal(jax.random.key(2), (20, 2))
        adv = jax.random.normal(jax.random.key(3), (20,))
        valid = jnp.arange(20) < 17
        flat0, unravel = jax.flatten_util.ravel_pytree(theta0)

        def grad_of(form):
            return jax.grad(lambda f: inner_surrogate(policy.log_prob(unravel(f), x, a), adv, valid, form))

        np.testing.assert_allclose(grad_of("ratio")(flat0), grad_of("logprob")(flat0), rtol=1e-10)
        anchor = policy.log_prob(theta0, x, a)

        def weighted(f):
            return -jnp.sum(jnp.where(valid, adv * jnp.exp(policy.log_prob(unravel(f), x, a) - anchor), 0.0)) / 17

        v = jax.random.normal(jax.random.key(4), flat0.shape)
        hvp = jax.jvp(grad_of("ratio"), (flat0,), (v,))[1]
        eps = 1e-5
        numeric = (jax.grad(weighted)(flat0 + eps * v) - jax.grad(weighted)(flat0 - eps * v)) / (2 * eps)
        np.testing.assert_allclose(hvp, numeric, rtol=1e-5, atol=1e-9)
        logprob_hvp = jax.jvp(grad_of("logprob"), (flat0,), (v,))[1]
        assert float(jnp.max(jnp.abs(hvp - logprob_hvp))) > 1e-3  # the extra term is there


def test_first_order_leaves_the_advantage_network_without_gradient(tiny_learner):
    with jax.enable_x64(True):
        learner, hyper = tiny_learner("norml", first_order=True, inner_lr_type="scalar")
        params, train, test, advantages = sampled_problem(learner, hyper)
        grads = jax.jit(jax.grad(learner.outer_loss))(params, hyper, train, test, advantages)
        assert all(float(jnp.max(jnp.abs(g))) == 0.0 for g in jax.tree_util.tree_leaves(grads["advantage"]))
        assert float(jnp.abs(grads["inner_lr"])) > 0  # alpha still learns: -sg(g) . dL/dtheta_i


@pytest.mark.slow
def test_reused_sampling_pass_gives_the_general_updates_gradient(tiny_learner):
    learner, hyper = tiny_learner("norml", inner_lr_type="per_parameter")
    state = learner.init(jax.random.key(0), hyper)
    fast_state, fast_metrics = jax.jit(learner.iteration)(state)
    general = type(learner).single_outer_step
    try:
        type(learner).single_outer_step = property(lambda self: False)
        slow_state, slow_metrics = jax.jit(learner.iteration)(state)
    finally:
        type(learner).single_outer_step = general
    for a, b in zip(
        jax.tree_util.tree_leaves(fast_state.params), jax.tree_util.tree_leaves(slow_state.params), strict=True
    ):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(fast_metrics["grad_norm"], slow_metrics["grad_norm"], rtol=1e-4)


@pytest.mark.slow
def test_norml_adaptation_cannot_see_rewards(tiny_learner):
    learner, hyper = tiny_learner("norml")
    params, train, _, _ = sampled_problem(learner, hyper)
    other_rewards = train._replace(rewards=jax.random.normal(jax.random.key(5), train.rewards.shape) * 100)
    adapt = jax.jit(learner.adapt_tasks)
    a, b = adapt(params, hyper, train), adapt(params, hyper, other_rewards)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    # the same change does move MAML's adapted parameters (the check above can fail)
    maml, hyper = tiny_learner("maml-offset")
    params, train, _, _ = sampled_problem(maml, hyper)
    adapt = jax.jit(maml.adapt_tasks)
    moved = adapt(params, hyper, train._replace(rewards=train.rewards * -3.0 + 1.0))
    same = adapt(params, hyper, train)
    assert any(
        float(jnp.max(jnp.abs(x - y))) > 1e-6
        for x, y in zip(jax.tree_util.tree_leaves(moved), jax.tree_util.tree_leaves(same), strict=True)
    )


@pytest.mark.slow
def test_exploring_policy_has_no_offset_and_adapted_policy_has_it(tiny_learner):
    learner, hyper = tiny_learner("norml", inner_lr_init=0.0)  # alpha = 0: adapted = theta + offset exactly
    params = learner.init_params(jax.random.key(0), hyper)
    params["offset"] = tree_map(lambda p: jnp.full_like(p, 0.25), params["offset"])
    tasks = learner.env.sample_tasks(jax.random.key(1), 2)
    sample = jax.jit(learner.sample, static_argnames="per_task_params")
    train = sample(params["policy"], tasks, jax.random.key(2), per_task_params=False)
    adapted = jax.jit(learner.adapt_tasks)(params, hyper, train)
    for a, p in zip(jax.tree_util.tree_leaves(adapted), jax.tree_util.tree_leaves(params["policy"]), strict=True):
        np.testing.assert_allclose(a, jnp.broadcast_to(p + 0.25, a.shape), rtol=1e-6)
    test = sample(adapted, tasks, jax.random.key(3), per_task_params=True)
    meta_plus_offset = tree_map(jnp.add, params["policy"], params["offset"])
    s_train, a_train = train.transitions.observations, train.transitions.actions
    s_test, a_test = test.transitions.observations, test.transitions.actions
    np.testing.assert_allclose(train.log_probs, learner.policy.log_prob(params["policy"], s_train, a_train), atol=1e-4)
    np.testing.assert_allclose(test.log_probs, learner.policy.log_prob(meta_plus_offset, s_test, a_test), atol=1e-4)
    # and the iteration samples D_train with theta: the offset changes nothing before adaptation
    state = learner.init(jax.random.key(4), hyper)
    with_offset = state._replace(params={**state.params, "offset": params["offset"]})
    iteration = jax.jit(learner.iteration)
    _, m0 = iteration(state)
    _, m1 = iteration(with_offset)
    assert float(m0["pre_return"]) == float(m1["pre_return"])
    assert float(m0["post_return"]) != float(m1["post_return"])


def test_domain_randomization_does_not_adapt(tiny_learner):
    learner, hyper = tiny_learner("dr")
    params, train, _, _ = sampled_problem(learner, hyper)
    assert set(params) == {"policy"}
    adapted = learner.adapt_tasks(params, hyper, train)
    for a, p in zip(jax.tree_util.tree_leaves(adapted), jax.tree_util.tree_leaves(params["policy"]), strict=True):
        np.testing.assert_array_equal(a, jnp.broadcast_to(p, a.shape))


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["dr", "maml", "maml-offset", "maml-laf", "norml"])
def test_every_algorithm_iterates_with_finite_metrics(algo, tiny_learner):
    learner, hyper = tiny_learner(algo, ppo_epochs=2, ppo_minibatches=2)
    state = learner.init(jax.random.key(0), hyper)
    step = jax.jit(learner.iteration)
    for _ in range(3):
        state, metrics = step(state)
    assert int(state.iteration) == 3
    assert all(np.isfinite(float(v)) for v in metrics.values())


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["norml", "maml-offset"])
def test_offset_only_evaluation_is_the_adaptation_without_its_step(algo, tiny_learner):
    # with alpha = 0 the adapted policy is theta + offset, and the offset-only episodes share
    # the post-adaptation noise: the returns agree to rounding (XLA may fuse the two programs'
    # arithmetic differently: at the lowest versions they differ in the last bit, 1e-7 relative)
    learner, hyper = tiny_learner(algo, inner_lr_init=0.0, inner_lr_type="fixed")
    params, _, _, _ = sampled_problem(learner, hyper)
    tasks = learner.env.heldout_tasks(3)
    evaluate = jax.jit(lambda p, h, k: learner.evaluate(p, h, tasks, k, offset_only=True))
    out = evaluate(params, hyper, jax.random.key(4))
    assert out["offset_returns"].shape == out["post_returns"].shape == (3, learner.spec.rollouts_per_task)
    np.testing.assert_allclose(out["offset_returns"], out["post_returns"], rtol=1e-6, atol=0)
    # with a step, the adapted policies differ per task and so do their returns
    stepped, stepped_hyper = tiny_learner(algo, inner_lr_init=0.3, inner_lr_type="fixed")
    assert stepped == learner  # alpha is data: the same learner, another fixed step size
    out = evaluate(params, stepped_hyper, jax.random.key(4))
    assert not np.allclose(out["offset_returns"], out["post_returns"])
    # and the offset itself matters: theta alone (the pre-adaptation policy) scores otherwise
    assert not np.allclose(out["offset_returns"], out["pre_returns"])


@pytest.mark.slow
def test_offset_only_returns_need_an_offset(tiny_learner):
    learner, hyper = tiny_learner("maml-laf")
    params = learner.init_params(jax.random.key(0), hyper)
    out = learner.evaluate(params, hyper, learner.env.heldout_tasks(2), jax.random.key(1), offset_only=True)
    assert set(out) == {"pre_returns", "post_returns"}


def test_presampling_surrogate_is_the_score_of_d_train_times_the_adapted_advantage(tiny_learner):
    """-w mean_i A_i mean_t log pi(a|s) on D_train_i, A_i = (R_i - mean of the other tasks' R) / std."""
    with jax.enable_x64(True):
        learner, hyper = tiny_learner("norml", presampling_weight=0.7, num_tasks=3)
        params, train, test, _ = sampled_problem(learner, hyper)
        returns = np.asarray(test.rewards).sum(axis=-1).mean(axis=-1)  # [M]
        others = np.array([np.delete(returns, i).mean() for i in range(3)])
        advantages = (returns - others) / returns.std()
        valid = np.asarray(train.valid)
        scores = [
            np.sum(np.where(valid[i], learner.policy.log_prob(params["policy"], o, a), 0.0)) / valid[i].sum()
            for i, (o, a) in enumerate(zip(train.transitions.observations, train.transitions.actions, strict=True))
        ]
        expected = -0.7 * np.mean(advantages * np.asarray(scores))
        value, grads = jax.jit(jax.value_and_grad(learner.presampling_surrogate))(params, train, test)
        np.testing.assert_allclose(value, expected, rtol=1e-7)  # the std carries a 1e-8 guard
        assert abs(expected) > 1e-6
        # only the sampling policy theta sampled D_train: the other groups get no gradient
        assert float(optax.tree.norm(grads["policy"])) > 1e-6
        for group in set(grads) - {"policy"}:
            assert float(optax.tree.norm(grads[group])) == 0.0


@pytest.mark.parametrize("ppo_epochs", [1, 2])
def test_presampling_term_joins_the_first_outer_step(ppo_epochs, tiny_learner):
    """The first step's gradient is grad(outer loss) + grad(presampling surrogate), on either path."""
    with jax.enable_x64(True):
        learner, hyper = tiny_learner("norml", presampling_weight=0.5, ppo_epochs=ppo_epochs)
        plain, _ = tiny_learner("norml", ppo_epochs=ppo_epochs)
        params, train, test, advantages = sampled_problem(learner, hyper)
        outer = jax.jit(jax.grad(plain.outer_loss))(params, hyper, train, test, advantages)
        extra = jax.jit(jax.grad(learner.presampling_surrogate))(params, train, test)
        opt_state = learner.optimizer(hyper).init(params)
        key = jax.random.key(5)

        def first_grad_norm(which):
            @jax.jit
            def norm(params, opt_state, train, test, key):
                adapted, adapt_vjp = which.adapt_tasks_with_vjp(params, hyper, train)
                return which.outer_update(params, hyper, opt_state, train, test, adapted, adapt_vjp, key)[2][
                    "grad_norm"
                ]

            return norm(params, opt_state, train, test, key)

        np.testing.assert_allclose(
            first_grad_norm(learner), optax.tree.norm(tree_map(jnp.add, outer, extra)), rtol=1e-8
        )
        np.testing.assert_allclose(first_grad_norm(plain), optax.tree.norm(outer), rtol=1e-8)
        assert abs(float(optax.tree.norm(tree_map(jnp.add, outer, extra)) - optax.tree.norm(outer))) > 1e-6
