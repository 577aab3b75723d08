"""The data behind each figure, as plain dicts (written as FIGDIR/NAME.json).

learning curves, the learned advantage against the action angle, point trajectories, the
cheetah's body pitch and the post-update return against the number of adaptation rollouts.
"""

from __future__ import annotations

import functools
import math
import numbers
from collections.abc import Callable, Hashable, Sequence
from typing import Any

import numpy as np

from norml.config import TrainConfig
from norml.evaluation import heldout_key, heldout_program
from norml.figures.runs import FiguresError, Run, available_checkpoints, load_checkpoint, paper_name
from norml.statistics import bootstrap_band

DEFAULT_ROLLOUT_COUNTS = (1, 2, 5, 10, 25, 50)
ADVANTAGE_ANGLES = 360  # omega = 0, 1, ..., 359 degrees
MAX_ADVANTAGE_CHECKPOINTS = 8
TRAJECTORIES = 10
BAND = "95 % percentile bootstrap of the mean over seeds (none for one seed)"
PANELS = ("meta", "meta_offset", "fine_tuned")
# the algorithms each comparison draws (the lowest seed with a checkpoint of each, or all its seeds)
TRAJECTORY_ALGOS = ("norml", "maml-laf")
PITCH_ALGOS = ("norml", "dr")
ROLLOUT_COUNT_ALGOS = ("norml", "maml")


def rollout_counts_or_default(counts: Sequence[int] | None) -> tuple[int, ...]:
    """The K of the rollout-count figure: `counts` as a tuple, or the paper's six for None.

    FiguresError unless `counts` is a non-empty sequence of integers >= 1 (each K is an
    adaptation from K rollouts, compiled on its own).
    """
    if counts is None:
        return DEFAULT_ROLLOUT_COUNTS
    counts = tuple(counts)
    # numpy integers count as integers; a bool or a float does not
    if not counts or not all(isinstance(k, numbers.Integral) and not isinstance(k, bool) and k >= 1 for k in counts):
        raise FiguresError(f"rollout counts must be integers >= 1, got {counts}")
    return tuple(int(k) for k in counts)


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def clean(obj):
    """JSON-safe: NaN/Inf -> null, numpy scalars and arrays -> Python."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return _finite(obj)
    return obj


class Learners:
    """One MetaLearner (and its compiled functions) per learner spec: configs that differ only in
    the seed or hyperparameters share them (the functions take a state's `hyperparams`)."""

    def __init__(self):
        self._cache: dict[Any, Any] = {}

    def get(self, config: TrainConfig, name: Hashable, build: Callable[[Any], Any] | None):
        """`build(learner)` for the learner of `config`, cached under `name`; None: the learner."""
        from norml.learner import LearnerSpec, MetaLearner

        spec = LearnerSpec.from_config(config)
        key = (spec, name)
        if key not in self._cache:
            learner_key = (spec, None)
            if learner_key not in self._cache:
                self._cache[learner_key] = MetaLearner.from_spec(spec)
            learner = self._cache[learner_key]
            self._cache[key] = learner if build is None else build(learner)
        return self._cache[key]

    def learner(self, config: TrainConfig):
        """The MetaLearner of `config` (cached for every seed)."""
        return self.get(config, None, None)


def _band(per_seed: list[list[float]]) -> tuple[list[float], list | None, list | None]:
    """Mean over seeds of per_seed [seeds, points] and its 95 % bootstrap band (None for one seed)."""
    if len(per_seed) < 2:
        return [float(v) for v in np.mean(per_seed, axis=0)], None, None
    mean, low, high = bootstrap_band(np.asarray(per_seed, np.float64), 0.95)
    return mean.tolist(), low.tolist(), high.tolist()


def _run_fields(run: Run) -> dict:
    return {"run": run.name, "algo": run.algo, "seed": run.seed, "env": run.env}


# ---------------------------------------------------------------------------------- learning curves
def learning_curve_data(env: str, groups: dict[str, list[Run]]) -> dict:
    """Per algorithm: the mean over seeds of eval_post_return at every iteration all its seeds
    evaluated (or of the training post_return where a seed has no evaluation rows), with the
    95 % percentile-bootstrap band of the mean (band_low, band_high: None for one seed)."""
    algorithms = {}
    for algo, runs in groups.items():
        runs = [r for r in runs if r.metrics]
        if not runs:
            continue
        held_out = all(any("eval_post_return" in row for row in r.metrics) for r in runs)
        key = "eval_post_return" if held_out else "post_return"
        series = []
        for r in runs:
            series.append(
                {
                    row["iteration"]: float(row[key])
                    for row in r.metrics
                    if isinstance(row.get(key), (int, float)) and math.isfinite(row[key])
                }
            )
        iterations = sorted(set.intersection(*(set(s) for s in series)))
        per_seed = [[s[i] for i in iterations] for s in series]
        means, low, high = _band(per_seed) if iterations else ([], None, None)
        algorithms[algo] = {
            "label": paper_name(algo),
            "source": key,
            "held_out": held_out,
            "seeds": [r.seed for r in runs],
            "runs": [r.name for r in runs],
            "iterations": iterations,
            "mean": means,
            "band_low": low,
            "band_high": high,
            "per_seed": per_seed,
        }
    return {"figure": "learning_curves", "env": env, "band": BAND, "algorithms": algorithms}


# ---------------------------------------------------------------------------------- learned advantage
def _advantage_inputs(env, omegas):
    """s = (0, 0), unit actions at angles omegas, s' from the task phi = 0 (the env's own step)."""
    import jax
    import jax.numpy as jnp

    from norml.envs.point import PointState, PointTask
    from norml.rollouts import Transitions

    actions = jnp.stack([jnp.cos(omegas), jnp.sin(omegas)], axis=-1)
    starts = jnp.zeros_like(actions)
    task = PointTask(jnp.zeros(()))
    step = jax.vmap(lambda s, a: env.step(PointState(s), a, task).observation)
    nexts = step(starts, actions)
    return Transitions(starts, actions, nexts, jnp.ones(omegas.shape, bool))


def angle_index(degrees: float) -> int:
    """Index of the angle `degrees` in advantage_data's omega grid."""
    return int(degrees * ADVANTAGE_ANGLES / 360)


def _pick(steps: list[int], most: int) -> list[int]:
    if len(steps) <= most:
        return list(steps)
    index = np.unique(np.round(np.linspace(0, len(steps) - 1, most)).astype(int))
    return [steps[i] for i in index]


def advantage_data(run: Run, learners: Learners, max_checkpoints: int = MAX_ADVANTAGE_CHECKPOINTS) -> dict:
    """A_psi over omega at (up to `max_checkpoints` of) the run's checkpoints."""
    import jax
    import jax.numpy as jnp

    learner = learners.learner(run.config)
    degrees = np.arange(ADVANTAGE_ANGLES, dtype=np.float64) * (360.0 / ADVANTAGE_ANGLES)
    transitions = _advantage_inputs(learner.env, jnp.asarray(np.deg2rad(degrees), jnp.float32))
    compute = learners.get(run.config, "advantage", lambda lrn: jax.jit(lambda p, t: lrn.learned_advantages(p, t)))
    available = available_checkpoints(run)
    curves = []
    for step in _pick(available, max_checkpoints):
        state, iteration = load_checkpoint(run, step)
        values = np.asarray(jax.device_get(compute(state.params, transitions)), np.float64)
        curves.append(
            {
                "iteration": iteration,
                "advantage": values.tolist(),
                "argmax_deg": float(degrees[int(np.argmax(values))]),
                "a0_minus_a180": float(values[angle_index(0)] - values[angle_index(180)]),
                "min": float(values.min()),
                "max": float(values.max()),
            }
        )
    return {
        **_run_fields(run),
        "omega_deg": degrees.tolist(),
        "state": [0.0, 0.0],
        "task_rotation": 0.0,
        "next_state": np.asarray(transitions.next_observations).tolist(),
        "available_checkpoints": available,
        "checkpoints": curves,
    }


# ---------------------------------------------------------------------------------- trajectories
def _paths(batch) -> list[list[list[float]]]:
    """Positions of every rollout of a [1, R, H, 2] point batch: the start, then each step's s'."""
    obs = np.asarray(batch.transitions.observations)[0]
    nxt = np.asarray(batch.transitions.next_observations)[0]
    valid = np.asarray(batch.transitions.valid)[0]
    out = []
    for r in range(obs.shape[0]):
        steps = int(valid[r].sum())
        out.append(np.concatenate([obs[r, :1], nxt[r, :steps]], axis=0).tolist())
    return out


def trajectory_data(run: Run, learners: Learners, seed: int, count: int = TRAJECTORIES) -> dict:
    """`count` rollouts on phi = 0 of the meta-policy, meta + offset (no gradient step) and the
    policy fine-tuned from K = rollouts_per_task rollouts of the meta-policy."""
    import jax
    import jax.numpy as jnp

    from norml.envs.point import GOAL, PointTask
    from norml.rollouts import episode_returns

    state, iteration = load_checkpoint(run)
    params = state.params
    k = run.config.rollouts_per_task
    tasks = PointTask(jnp.zeros((1,), jnp.float32))

    def build(learner):
        def fn(params, hyper, key):
            keys = jax.random.split(key, 4)
            meta = learner.sample(params["policy"], tasks, keys[0], per_task_params=False, num_rollouts=count)
            out = {"meta": meta}
            if "offset" in params:
                shifted = jax.tree_util.tree_map(jnp.add, params["policy"], params["offset"])
                out["meta_offset"] = learner.sample(shifted, tasks, keys[1], per_task_params=False, num_rollouts=count)
            data = learner.sample(params["policy"], tasks, keys[2], per_task_params=False, num_rollouts=k)
            adapted = learner.adapt_tasks(params, hyper, data)
            out["fine_tuned"] = learner.sample(adapted, tasks, keys[3], per_task_params=True, num_rollouts=count)
            return out

        return jax.jit(fn)

    program = learners.get(run.config, "trajectories", build)
    batches = jax.device_get(program(params, state.hyperparams, jax.random.key(seed)))
    panels = {}
    for name in PANELS:
        if name not in batches:
            continue
        batch = batches[name]
        paths = _paths(batch)
        finals = np.array([p[-1] for p in paths])
        panels[name] = {
            "paths": paths,
            "returns": np.asarray(episode_returns(batch))[0].tolist(),
            "final_distance": np.linalg.norm(finals - np.asarray(GOAL), axis=-1).tolist(),
            "final_spread": float(np.linalg.norm(finals - finals.mean(0), axis=-1).mean()),
        }
    return {
        **_run_fields(run),
        "iteration": iteration,
        "task_rotation": 0.0,
        "adapt_rollouts": k,
        "panels": panels,
    }


# ---------------------------------------------------------------------------------- cheetah pitch
def pitch_data(run: Run, learners: Learners, seed: int) -> dict:
    """Body pitch (info["pitch"], radians) at every step of the adapted policies' rollouts on the
    held-out tasks (for dr, which does not adapt, its policy's)."""
    import jax

    state, iteration = load_checkpoint(run)
    c = run.config
    learner = learners.learner(c)
    tasks = learner.env.heldout_tasks(c.eval_tasks)

    def build(learner):
        def fn(params, hyper, key):
            k1, k2 = jax.random.split(key)
            data = learner.sample(params["policy"], tasks, k1, per_task_params=False)
            adapted = learner.adapt_tasks(params, hyper, data)
            post = learner.sample(adapted, tasks, k2, per_task_params=True)
            return post.info["pitch"], post.valid, post.rewards.sum(-1)

        return jax.jit(fn)

    program = learners.get(c, "pitch", build)
    pitch, valid, returns = jax.device_get(program(state.params, state.hyperparams, jax.random.key(seed)))
    values = np.asarray(pitch, np.float64)[np.asarray(valid)]
    return {
        **_run_fields(run),
        "iteration": iteration,
        "tasks": c.eval_tasks,
        "rollouts_per_task": c.rollouts_per_task,
        "pitch": values.tolist(),
        "mean": float(values.mean()),
        "std": float(values.std()),
        "percentiles": {str(q): float(np.percentile(values, q)) for q in (5, 25, 50, 75, 95)},
        "mean_return": float(np.mean(returns)),
    }


def pitch_figure_data(env: str, chosen: dict[str, Run], learners: Learners, seed: int) -> dict:
    """pitch_data of each chosen run (algo -> run), with histograms over 40 shared bins."""
    per_algo = {algo: pitch_data(r, learners, seed) for algo, r in chosen.items()}
    lo = min(min(d["pitch"]) for d in per_algo.values())
    hi = max(max(d["pitch"]) for d in per_algo.values())
    edges = np.linspace(lo, hi if hi > lo else lo + 1e-3, 41)
    for d in per_algo.values():
        d["histogram"] = np.histogram(d["pitch"], bins=edges)[0].tolist()
    return {"figure": "pitch", "env": env, "seed": seed, "bin_edges": edges.tolist(), "algorithms": per_algo}


# ---------------------------------------------------------------------------------- rollout counts
def rollout_count_data(
    env: str, groups: dict[str, list[Run]], learners: Learners, counts: tuple[int, ...], seed: int
) -> dict:
    """Per algorithm and K: post-update (and pre-update) held-out return from the latest checkpoints.
    Mean over seeds with the 95 % percentile-bootstrap band of the mean over seeds (post_band_low,
    post_band_high: None for one seed)."""
    import jax

    algorithms = {}
    for algo, runs in groups.items():
        per_seed_post, per_seed_pre = [], []
        used = []
        for run in runs:
            state, iteration = load_checkpoint(run)
            c = run.config
            post_row, pre_row = [], []
            for k in counts:
                build = functools.partial(
                    heldout_program, num_tasks=c.eval_tasks, adapt_rollouts=k, score_episodes=c.rollouts_per_task
                )
                fn = learners.get(c, ("evaluate", k), build)
                out = jax.device_get(fn(state.params, state.hyperparams, heldout_key(seed, k)))
                post_row.append(float(np.mean(out["post_returns"])))
                pre_row.append(float(np.mean(out["pre_returns"])))
            per_seed_post.append(post_row)
            per_seed_pre.append(pre_row)
            used.append(
                {
                    "run": run.name,
                    "seed": run.seed,
                    "iteration": iteration,
                    "heldout_tasks": c.eval_tasks,
                    "score_episodes": c.rollouts_per_task,
                }
            )
        means, low, high = _band(per_seed_post)
        algorithms[algo] = {
            "label": paper_name(algo),
            "runs": used,
            "seeds": [r.seed for r in runs],
            "band": BAND if len(runs) >= 2 else "none (one seed)",
            "post_mean": means,
            "post_band_low": low,
            "post_band_high": high,
            "pre_mean": np.mean(per_seed_pre, axis=0).tolist(),
            "per_seed_post": per_seed_post,
            "per_seed_pre": per_seed_pre,
        }
    return {
        "figure": "rollout_counts",
        "env": env,
        "rollout_counts": list(counts),
        "seed": seed,
        "algorithms": algorithms,
    }
