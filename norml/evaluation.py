"""`norml eval`: held-out returns of a run's checkpoint with confidence intervals."""

from __future__ import annotations

from norml.statistics import mean_and_half_width, per_task_mean_and_ci

__all__ = ["evaluate_run", "mean_and_half_width", "per_task_mean_and_ci"]


def evaluate_run(
    run_dir,
    checkpoint_step: int | None = None,
    num_tasks: int | None = None,
    adapt_rollouts: tuple[int, ...] = (1, 5, 25),
    adapt_steps: int = 1,
    score_episodes: int | None = None,
    deterministic: bool = False,
    seed: int = 0,
) -> dict:
    """Held-out evaluation of a run's checkpoint: pre- vs post-adaptation returns for each K.

    For each held-out task, the meta-policy is scored over E episodes; then it is adapted from
    K of its rollouts (each K of `adapt_rollouts`) over `adapt_steps` inner steps and the
    adapted policy is scored over E episodes. For an algorithm with an offset, theta + offset
    without the inner step is scored too ("offset_return", with the post-adaptation episodes'
    noise): the part of post - pre that is the same for every task. Means run over tasks x
    episodes; the 95 % Student-t half-widths over the task means (each task's episodes averaged
    first: they are correlated).
    """
    from pathlib import Path

    import jax

    from norml.learner import MetaLearner
    from norml.training import checkpoint

    run_dir = Path(run_dir)
    path = (
        (run_dir / checkpoint.CHECKPOINT_DIR / checkpoint.step_name(checkpoint_step))
        if checkpoint_step is not None
        else checkpoint.latest_dir(run_dir)
    )
    if not path.is_dir():
        steps = checkpoint.available(run_dir)
        raise checkpoint.CheckpointError(
            f"no checkpoint at step {checkpoint_step} in {str(run_dir)!r}; available: {steps}"
        )
    state, config = checkpoint.load(path)
    learner = MetaLearner.from_config(config)
    n = num_tasks or config.eval_tasks
    tasks = learner.env.heldout_tasks(n)
    e = score_episodes or config.rollouts_per_task

    def evaluator(k: int):
        return jax.jit(
            lambda p, key: learner.evaluate(p, tasks, key, k, e, adapt_steps, deterministic, offset_only=True)
        )

    rows = []
    for k in adapt_rollouts:
        out = jax.device_get(evaluator(k)(state.params, jax.random.fold_in(jax.random.key(seed), k)))
        pre, pre_hw = per_task_mean_and_ci(out["pre_returns"])
        post, post_hw = per_task_mean_and_ci(out["post_returns"])
        rows.append(
            {
                "adapt_rollouts": k,
                "pre_return": pre,
                "pre_return_ci95": pre_hw,
                "post_return": post,
                "post_return_ci95": post_hw,
            }
        )
        if "offset_returns" in out:
            rows[-1]["offset_return"], rows[-1]["offset_return_ci95"] = per_task_mean_and_ci(out["offset_returns"])
    return {
        "run_dir": str(run_dir),
        "checkpoint": path.name,
        "iteration": int(state.iteration),
        "env": config.env,
        "algo": config.algo,
        "heldout_tasks": n,
        "score_episodes": e,
        "adapt_steps": adapt_steps,
        "deterministic": deterministic,
        "seed": seed,
        "results": rows,
    }
