"""Diagnostics of training checkpoints: the float32 baseline fit, and what grows before a collapse.

usage: python scripts/diagnose_checkpoint.py RUN_DIR [RUN_DIR ...] --out FILE.jsonl [--steps 100,200]

For every (chosen) checkpoint of every run it samples one meta-iteration's data with a fixed key
and appends one JSON row:
- the float32 per-task linear baseline (norml.learner.advantages) against a float64 reference:
  numpy lstsq with ridge 1e-5, grown x10 until the fit is finite; the Gram matrices' condition
  numbers; the fit error relative to the returns' RMS and to the advantages' spread; and the
  cosine between the meta-gradient computed with the float32 fits and with the float64 fits
  (MAML-type algorithms: inner and outer fits; NoRML: the outer fit, the inner step has none);
- the scales that could blow up: the inner step's norm, the adapted log-std, A_psi's output,
  the offset, the meta-gradient norm, and the policy means |mu| of the meta-policy, meta-policy
  + offset and adapted policies on D_train, with the fraction of clipped test actions.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from norml import run_dir
from norml.learner import MetaLearner
from norml.learner.advantages import normalize_advantages
from norml.training import checkpoint

KEY_SEED = 12345
REFERENCE_RIDGE_GROWTH = 10.0


def float64_advantages(x, rewards, valid, discount, horizon, ridge, whiten):
    """One task's G_t - b(s_t, t) with a float64 lstsq baseline; also the Gram condition number."""
    x, rewards, valid = np.asarray(x, np.float64), np.asarray(rewards, np.float64), np.asarray(valid)
    k, h = rewards.shape
    returns, running = np.zeros_like(rewards), np.zeros(k)
    for t in range(h - 1, -1, -1):
        running = np.where(valid[:, t], rewards[:, t] + discount * running, 0.0)
        returns[:, t] = running
    time = np.broadcast_to((np.arange(h) / horizon)[None, :, None], (k, h, 1))
    phi = np.concatenate([x, x**2, x**3, time, time**2, time**3, np.ones_like(time)], -1).reshape(k * h, -1)
    w, y = valid.reshape(-1).astype(np.float64), returns.reshape(-1)
    if whiten:
        n = max(w.sum(), 1.0)
        mean = (w * y).sum() / n
        std = np.sqrt((w * (y - mean) ** 2).sum() / n) + 1e-8
        y = (y - mean) / std
    condition = float(np.linalg.cond((phi * w[:, None]).T @ phi))
    while True:  # ridge regression as an augmented least-squares problem
        a = np.concatenate([phi * np.sqrt(w)[:, None], np.sqrt(ridge) * np.eye(phi.shape[1])])
        coef = np.linalg.lstsq(a, np.concatenate([y * np.sqrt(w), np.zeros(phi.shape[1])]), rcond=None)[0]
        if np.all(np.isfinite(coef)):
            break
        ridge *= REFERENCE_RIDGE_GROWTH
    prediction = phi @ coef * w
    if whiten:
        prediction = (prediction * std + mean) * w
    advantages = (returns.reshape(-1) - prediction).reshape(k, h)
    return np.where(valid, advantages, 0.0), returns, condition


def _flat(tree):
    return jnp.concatenate([jnp.ravel(leaf) for leaf in jax.tree_util.tree_leaves(tree)])


def diagnose(path: Path) -> dict:
    state, c = checkpoint.load(path)
    learner = MetaLearner.from_config(c)
    params = state.params
    task_key, train_key, test_key = jax.random.split(jax.random.key(KEY_SEED), 3)
    tasks = learner.env.sample_tasks(task_key, c.num_tasks)
    train = learner.sample(params["policy"], tasks, train_key, per_task_params=False)
    adapted, adapt_vjp = learner.adapt_tasks_with_vjp(params, state.hyperparams, train)
    test = learner.sample(adapted, tasks, test_key, per_task_params=True)

    def fit64(batch, i):
        return float64_advantages(  # the baseline's features are normalized observations
            np.asarray(learner.env.normalize_observation(batch.transitions.observations[i])),
            batch.rewards[i],
            batch.transitions.valid[i],
            c.discount,
            c.horizon,
            c.baseline_ridge,
            c.whiten_baseline_targets,
        )

    inner_fit = learner.algorithm.adapts and not learner.algorithm.learned_advantage
    adapted64, adapt_vjp64 = adapted, adapt_vjp
    if inner_fit:  # MAML's inner step from float64-fitted reward advantages
        inner = jnp.asarray(np.stack([fit64(train, i)[0] for i in range(c.num_tasks)]), jnp.float32)
        if c.normalize_inner_advantages:
            inner = jax.vmap(normalize_advantages)(inner, train.valid)

        def step(p):
            return jax.vmap(lambda b, a: learner._inner_step(p, state.hyperparams, b.transitions, a))(train, inner)

        adapted64, adapt_vjp64 = jax.vjp(step, params)

    outer32 = jax.vmap(learner.outer_advantages)(test)
    raw32 = jax.vmap(learner.baseline_advantages)(test.transitions, test.rewards)
    fit_errors, spread_errors, conditions, outer64 = [], [], [], []
    for i in range(c.num_tasks):
        a64, returns, condition = fit64(test, i)
        valid = np.asarray(test.valid[i])
        a32 = np.asarray(raw32[i])
        error = np.sqrt(np.mean((a32[valid] - a64[valid]) ** 2))
        fit_errors.append(float(error / (np.sqrt(np.mean(returns[valid] ** 2)) + 1e-12)))
        spread_errors.append(float(error / (np.std(a64[valid]) + 1e-12)))
        conditions.append(condition)
        outer64.append(a64)
    outer64 = jnp.asarray(np.stack(outer64), jnp.float32)
    if c.normalize_outer_advantages:
        outer64 = jax.vmap(normalize_advantages)(outer64, test.valid)

    def meta_gradient(advantages, adapted, vjp):
        def surrogate(a):
            return jnp.mean(jax.vmap(learner.adapted_surrogate)(a, test, advantages))

        return _flat(vjp(jax.grad(surrogate)(adapted))[0])

    g32, g64 = meta_gradient(outer32, adapted, adapt_vjp), meta_gradient(outer64, adapted64, adapt_vjp64)
    x = train.transitions.observations  # physical: the policy normalizes them itself

    def biggest(mu):
        return float(jnp.mean(jnp.max(jnp.abs(mu), -1)[train.valid]))

    row = {
        "run": str(path.parent.parent),
        "env": c.env,
        "algo": c.algo,
        "seed": c.seed,
        "iteration": int(state.iteration),
        "pre_return": float(jnp.mean(jnp.sum(train.rewards, -1))),
        "post_return": float(jnp.mean(jnp.sum(test.rewards, -1))),
        "inner_fit_compared": bool(inner_fit),
        "gram_condition_median": float(np.median(conditions)),
        "gram_condition_max": float(np.max(conditions)),
        "fit_error_over_returns_rms_max": max(fit_errors),
        "fit_error_over_advantage_spread_max": max(spread_errors),
        "meta_gradient_cosine_f32_vs_f64": float(g32 @ g64 / (jnp.linalg.norm(g32) * jnp.linalg.norm(g64) + 1e-30)),
        "meta_gradient_norm": float(jnp.linalg.norm(g32)),
        "meta_gradient_norm_f64": float(jnp.linalg.norm(g64)),
        "meta_log_std": np.asarray(params["policy"]["log_std"]).tolist(),
        "adapted_log_std_min": float(jnp.min(adapted["log_std"])),
        "adapted_log_std_max": float(jnp.max(adapted["log_std"])),
        "mean_abs_mu_meta": biggest(learner.policy.mean(params["policy"], x)),
        "mean_abs_mu_adapted": biggest(jax.vmap(learner.policy.mean)(adapted, x)),
        "clipped_test_action_fraction": float(jnp.mean(jnp.abs(test.transitions.actions[test.valid]) > 1.0)),
    }
    step = jax.tree_util.tree_map(lambda a, p: a - p[None], adapted, params["policy"])
    if "offset" in params:
        step = jax.tree_util.tree_map(lambda d, o: d - o[None], step, params["offset"])
        shifted = jax.tree_util.tree_map(jnp.add, params["policy"], params["offset"])
        row["mean_abs_mu_meta_plus_offset"] = biggest(learner.policy.mean(shifted, x))
        row["offset_norm"] = float(optax.tree.norm(params["offset"]))
    row["inner_step_norm_max"] = float(jnp.max(jax.vmap(optax.tree.norm)(step)))
    if "advantage" in params:
        values = learner.learned_advantages(params, train.transitions)[train.valid]
        row["a_psi_std"], row["a_psi_abs_max"] = float(jnp.std(values)), float(jnp.max(jnp.abs(values)))
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True, help="JSON lines file (appended to)")
    parser.add_argument("--steps", default="", help="checkpoint iterations to diagnose (default: all)")
    args = parser.parse_args(argv)
    steps = {int(s) for s in args.steps.split(",") if s}
    with open(args.out, "a") as f:
        for run in args.runs:
            for step in run_dir.available(run):
                if not steps or step in steps:
                    row = diagnose(run_dir.checkpoint_dir(run, step))
                    f.write(json.dumps(row) + "\n")
                    f.flush()
                    print(
                        f"{run} @ {step}: cosine {row['meta_gradient_cosine_f32_vs_f64']:.6f}, "
                        f"condition {row['gram_condition_max']:.2g}, |mu| adapted {row['mean_abs_mu_adapted']:.2f}"
                    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
