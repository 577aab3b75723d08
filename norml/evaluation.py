"""`norml eval`: held-out returns of a run's checkpoint with confidence intervals, and how
task-specific its adaptation is.

* `evaluate_run`: pre-, offset-only and post-adaptation returns for each K.
* `cross_task_run`: the cross-task matrix (adapt from task i's reward-free rollouts, act on task
  j) and its specificity, mean diagonal - mean off-diagonal: > 0 only when the adaptation is
  specific to the task it saw.
* `adaptation_bounds`: the run's post-adaptation return between a floor, DR (one robust policy),
  and a ceiling, the oracles (a policy trained with rewards on each held-out task alone): the
  share of the DR-to-oracle gap that adaptation closes.
* `adaptation_summary`: those numbers over seeds, with IQMs and 95 % stratified-bootstrap CIs.

Every held-out evaluation (training's too) runs `MetaLearner.evaluate` (or `cross_task`) on the
env's first N held-out tasks, `heldout_tasks(N)`: `heldout_evaluation` is that evaluation (training
compiles it into its own program), `heldout_program` the same, jitted.

Random numbers: one rule, `heldout_key(seed, stream)` = `fold_in(key(seed), stream)`.
* Training's evaluation after `iteration` iterations: `heldout_key(EVAL_SEED, iteration)`, the same
  for every seed, and apart from training's own key.
* `evaluate_run` (`norml eval`) and the rollout-count figure, adapting from K rollouts:
  `heldout_key(seed, K)` (seed: their `--seed`, 0 by default).
* `cross_task_run` draws its adaptation data from `heldout_key(seed, K)` and scores every policy
  on task j from `heldout_key(seed, SCORE_STREAM)`, as `heldout_returns` scores a DR or oracle
  run: all the policies compared on one task meet the same episodes' noise (common random
  numbers), so their differences are the policies' own.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from norml.errors import NormlError
from norml.statistics import interquartile_mean_ci, per_task_mean_and_ci

if TYPE_CHECKING:
    from collections.abc import Callable

    import jax

    from norml.learner import Hyperparams, MetaLearner

__all__ = [
    "EVAL_SEED",
    "SCORE_STREAM",
    "AdaptationError",
    "adaptation_bounds",
    "adaptation_summary",
    "cross_task_run",
    "evaluate_run",
    "heldout_evaluation",
    "heldout_key",
    "heldout_program",
    "needs_adaptation",
]

EVAL_SEED = 1_000_003  # training's evaluations draw their own randomness: they never shift training's RNG
SCORE_STREAM = 2**31 - 1  # fold_in data of the scoring key: apart from every K
NEEDS_ADAPTATION_SHARE = 0.6  # DR below 60 % of the oracle's return above standing: one policy does not suffice


class AdaptationError(NormlError, ValueError):
    """Bounds that do not fit the run: another env, no DR or oracle run, oracles of other tasks."""


def heldout_key(seed: int, stream) -> jax.Array:
    """The key of a held-out evaluation: `fold_in(key(seed), stream)` (the rule above).

    `stream` may be traced (training folds in the iteration inside its compiled program)."""
    import jax

    return jax.random.fold_in(jax.random.key(seed), stream)


def heldout_evaluation(
    learner: MetaLearner,
    num_tasks: int | None = None,
    adapt_rollouts: int | None = None,
    score_episodes: int | None = None,
    adapt_steps: int = 1,
    deterministic: bool = False,
    offset_only: bool = False,
) -> Callable[[dict, Hyperparams, jax.Array], dict]:
    """The held-out evaluation, not jitted: `evaluate(params, hyper, key)` -> `learner.evaluate`'s
    episode returns [tasks, E] on the env's first `num_tasks` held-out tasks (default: the spec's
    eval_tasks); K, E, adapt_steps, deterministic and offset_only as `MetaLearner.evaluate` takes them.

    Training traces it inside its own program; the tasks are drawn here, outside any program, so
    every caller scores the same tasks' bits."""
    tasks = learner.env.heldout_tasks(num_tasks or learner.spec.eval_tasks)

    def evaluate(params, hyper, key):
        return learner.evaluate(
            params, hyper, tasks, key, adapt_rollouts, score_episodes, adapt_steps, deterministic, offset_only
        )

    return evaluate


def heldout_program(
    learner: MetaLearner, *options: Any, **keyword_options: Any
) -> Callable[[dict, Hyperparams, jax.Array], dict]:
    """`heldout_evaluation(learner, *options, **keyword_options)`, jitted: (params, hyper, key) ->
    episode returns [tasks, E]."""
    import jax

    return jax.jit(heldout_evaluation(learner, *options, **keyword_options))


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
    import jax

    state, config, path = _load(run_dir, checkpoint_step)
    from norml.learner import MetaLearner

    learner = MetaLearner.from_config(config)
    n = num_tasks or config.eval_tasks
    e = score_episodes or config.rollouts_per_task

    rows = []
    for k in adapt_rollouts:
        program = heldout_program(learner, n, k, e, adapt_steps, deterministic, offset_only=True)
        out = jax.device_get(program(state.params, state.hyperparams, heldout_key(seed, k)))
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


def _load(run_dir, checkpoint_step: int | None):
    """(state, config, checkpoint path) of a run's checkpoint (the latest for None)."""
    from norml.run_dir import checkpoint_dir
    from norml.training.checkpoint import load as load_checkpoint

    path = checkpoint_dir(run_dir, checkpoint_step)
    state, config = load_checkpoint(path)
    return state, config, path


# ---------------------------------------------------------------------------- task specificity
def _means(returns) -> list:
    """Per-task means of episode returns [..., E] -> (nested) lists of floats."""
    return np.asarray(returns, np.float64).mean(axis=-1).tolist()


def specificity(matrix) -> float:
    """Mean diagonal - mean off-diagonal of a square cross-task matrix [i adapted on, j acted on];
    nan for a single task. 0 when every row is the same (no task-specific adaptation)."""
    m = np.asarray(matrix, np.float64)
    if m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise ValueError(f"a cross-task matrix is square, got shape {m.shape}")
    n = m.shape[0]
    if n < 2:
        return math.nan
    # the mean over i != j of the gains m[j, j] - m[i, j]: the same quantity as the difference of
    # the two means, and exactly 0 (not a rounding residue) when every row is the same
    gains = np.diag(m)[None, :] - m
    return float(gains.sum() / (n * (n - 1)))


def cross_task_run(
    run_dir,
    checkpoint_step: int | None = None,
    num_tasks: int | None = None,
    adapt_rollouts: int | None = None,
    score_episodes: int | None = None,
    deterministic: bool = False,
    seed: int = 0,
) -> dict:
    """The cross-task matrix of a run's checkpoint on its env's first `num_tasks` held-out tasks.

    Entry [i][j]: the mean return over E episodes on task j of the policy adapted from K
    rollouts of the meta-policy on task i (K = `adapt_rollouts`, E = `score_episodes`, both
    default to the run's rollouts_per_task). Returns a dict with "matrix" [n][n], "pre" [n]
    (the meta-policy on each task), "post" [n] (the diagonal), "offset" [n] or None (theta +
    offset), "standing" [n] (the zero action), their means ("pre_return", "post_return",
    "offset_return", "standing_return"), "specificity" (mean diagonal - mean off-diagonal) and
    "post_minus_offset" (None without an offset), with the run's env, algo, seed and iteration.
    """
    import jax

    from norml.learner import MetaLearner

    state, config, path = _load(run_dir, checkpoint_step)
    learner = MetaLearner.from_config(config)
    n = num_tasks or config.eval_tasks
    k = adapt_rollouts or config.rollouts_per_task
    e = score_episodes or config.rollouts_per_task
    tasks = learner.env.heldout_tasks(n)
    data_key, score_key = heldout_key(seed, k), heldout_key(seed, SCORE_STREAM)
    program = jax.jit(lambda p, h, dk, sk: learner.cross_task(p, h, tasks, dk, sk, k, e, deterministic))
    out = jax.device_get(program(state.params, state.hyperparams, data_key, score_key))
    matrix = _means(out["cross"])
    post = [matrix[i][i] for i in range(n)]
    offset = _means(out["offset"]) if "offset" in out else None
    report = {
        "run_dir": str(run_dir),
        "checkpoint": path.name,
        "iteration": int(state.iteration),
        "env": config.env,
        "algo": config.algo,
        "run_seed": config.seed,
        "heldout_tasks": n,
        "adapt_rollouts": k,
        "score_episodes": e,
        "deterministic": deterministic,
        "seed": seed,
        "matrix": matrix,
        "pre": _means(out["pre"]),
        "post": post,
        "offset": offset,
        "standing": _means(out["standing"]),
    }
    for name in ("pre", "post", "offset", "standing"):
        report[f"{name}_return"] = None if report[name] is None else float(np.mean(report[name]))
    report["specificity"] = specificity(matrix)
    report["post_minus_offset"] = None if offset is None else report["post_return"] - report["offset_return"]
    return report


def heldout_returns(
    run_dir,
    num_tasks: int,
    score_episodes: int,
    deterministic: bool = False,
    seed: int = 0,
    checkpoint_step: int | None = None,
) -> dict:
    """The meta-policy's mean return on each of the first `num_tasks` held-out tasks, without
    adaptation, scored with `cross_task_run`'s scoring key: a bound's numbers (DR's, an oracle's).

    Returns {"run_dir", "env", "algo", "single_task", "eval_tasks", "iteration", "returns" [n]}.
    """
    import jax

    from norml.learner import MetaLearner

    state, config, _ = _load(run_dir, checkpoint_step)
    learner = MetaLearner.from_config(config)
    tasks = learner.env.heldout_tasks(num_tasks)
    score_key = heldout_key(seed, SCORE_STREAM)

    def score(params, key):
        theta = params["policy"]
        batch = learner.sample(
            theta, tasks, key, per_task_params=False, num_rollouts=score_episodes, deterministic=deterministic
        )
        return batch.rewards.sum(axis=-1)

    returns = jax.device_get(jax.jit(score)(state.params, score_key))
    return {
        "run_dir": str(run_dir),
        "env": config.env,
        "algo": config.algo,
        "single_task": config.single_task,
        "eval_tasks": config.eval_tasks,
        "iteration": int(state.iteration),
        "returns": _means(returns),
    }


# ---------------------------------------------------------------------------- bounds
def needs_adaptation(dr: float, oracle: float, standing: float, share: float = NEEDS_ADAPTATION_SHARE) -> bool:
    """True when one robust policy (DR) earns less than `share` of the oracle's return above
    standing: (dr - standing) < share * (oracle - standing)."""
    return bool(dr - standing < share * (oracle - standing))


def adaptation_bounds(report: dict, dr: list[dict], oracles: list[dict]) -> dict:
    """Where a cross-task report's post-adaptation return lies between DR and the oracles.

    `report`: `cross_task_run`'s; `dr`: `heldout_returns` of DR runs on the same env (one per
    seed; their per-task returns are averaged); `oracles`: `heldout_returns` of oracle runs, at
    least one for every held-out task j of the report (a run with single_task j and eval_tasks
    n; each held-out task's oracles are averaged, and an oracle's return on task j is its entry j).
    Returns per-task "dr", "oracle", "standing" and their means, "gap_closed" = (post - DR) /
    (oracle - DR), "offset_gap_closed" (theta + offset in place of post, None without an
    offset), "dr_share" = (DR - standing) / (oracle - standing) and "needs_adaptation".
    """
    n = report["heldout_tasks"]
    if not dr:
        raise AdaptationError("the bounds need at least one DR run")
    for bound in [*dr, *oracles]:
        if bound["env"] != report["env"]:
            raise AdaptationError(f"{bound['run_dir']!r} is a run of {bound['env']!r}, not of {report['env']!r}")
        if len(bound["returns"]) != n:
            raise AdaptationError(f"{bound['run_dir']!r} was scored on {len(bound['returns'])} tasks, not {n}")
    for bound in dr:
        if bound["algo"] != "dr" or bound["single_task"] >= 0:
            raise AdaptationError(f"{bound['run_dir']!r} is not a DR run over every task")
    oracle = []
    for j in range(n):
        mine = [o for o in oracles if o["single_task"] == j and o["eval_tasks"] == n]
        if not mine:
            raise AdaptationError(
                f"no oracle for held-out task {j} of {n} (a run with single_task {j} and eval_tasks {n})"
            )
        oracle.append(float(np.mean([o["returns"][j] for o in mine])))
    floor = np.mean([b["returns"] for b in dr], axis=0).tolist()
    dr_mean, oracle_mean = float(np.mean(floor)), float(np.mean(oracle))
    standing_mean = report["standing_return"]
    gap = oracle_mean - dr_mean

    def closed(value):
        return None if value is None or gap == 0 else (value - dr_mean) / gap

    return {
        "dr": floor,
        "oracle": oracle,
        "standing": report["standing"],
        "dr_return": dr_mean,
        "oracle_return": oracle_mean,
        "standing_return": standing_mean,
        "gap_closed": closed(report["post_return"]),
        "offset_gap_closed": closed(report["offset_return"]),
        "dr_share": None if oracle_mean == standing_mean else (dr_mean - standing_mean) / (oracle_mean - standing_mean),
        "needs_adaptation": needs_adaptation(dr_mean, oracle_mean, standing_mean),
    }


def _interval(values: list[float]) -> dict:
    """IQM and 95 % bootstrap CI over seeds (None for the CI with fewer than 2 values)."""
    finite = [v for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return {"iqm": None, "ci95": None, "values": values}
    if len(finite) < 2:
        return {"iqm": finite[0], "ci95": None, "values": values}
    ci = interquartile_mean_ci(np.asarray(finite)[:, None])
    return {"iqm": ci.estimate, "ci95": [ci.low, ci.high], "values": values}


def adaptation_summary(reports: list[dict], bounds: list[dict] | None = None) -> dict:
    """Over the seeds of one algorithm: the IQM and 95 % stratified-bootstrap CI of "specificity",
    "post_minus_offset", "post_return", "pre_return", "offset_return" and, with `bounds` (one per
    report, in order), "gap_closed"; each entry {"iqm", "ci95", "values"} (the per-seed numbers)."""
    summary: dict[str, Any] = {
        name: _interval([r[name] for r in reports])
        for name in ("specificity", "post_minus_offset", "pre_return", "offset_return", "post_return")
    }
    if bounds is not None:
        if len(bounds) != len(reports):
            raise AdaptationError(f"{len(bounds)} bounds for {len(reports)} reports")
        summary["gap_closed"] = _interval([b["gap_closed"] for b in bounds])
        summary["offset_gap_closed"] = _interval([b["offset_gap_closed"] for b in bounds])
    summary["seeds"] = [r["run_seed"] for r in reports]
    return summary
