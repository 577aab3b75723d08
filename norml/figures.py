"""`norml figures`: the paper's figures (sections 6-7) drawn from run directories.

Every figure is computed first as plain data (a dict, written as FIGDIR/NAME.json), then drawn
with matplotlib's Agg backend as FIGDIR/NAME.png and NAME.pdf; FIGDIR/report.md holds the
numbers behind each figure as tables, and a line for each figure the run set cannot support.

  learning_curves_ENV     held-out post-adaptation return (eval_post_return) against iteration, mean
                          over seeds with a 95 % bootstrap band, one line per algorithm (Figs. 3a, 3c, 5b, 6a)
  advantage_ENV           A_psi(s=(0,0), a=(cos w, sin w), s') with s' from the task phi = 0 against w
                          in degrees (Cartesian, with zero line) at the run's checkpoints (point envs,
                          norml/maml-laf; Figs. 3b, 3d, which are polar)
  trajectories_ENV        10 trajectories of the meta-policy, meta + offset and the fine-tuned
                          policy on phi = 0, for norml and maml-laf (point envs; Fig. 4)
  pitch_ENV               body pitch of the adapted policies' rollouts, norml against dr (cheetah; Fig. 6b)
  rollout_counts_ENV      post-update return against the number of adaptation rollouts, norml
                          against maml, from the latest checkpoints on held-out tasks (Fig. 7)
  summary.json            final eval_post_return per seed of every (env, algo) group, with IQM,
                          bootstrap CIs, solve fractions and P(NoRML > X) (norml/seed_summary.py)

Bands over seeds are per-point percentile-bootstrap CIs of the mean (norml/statistics.py); they
stay within the seeds' range, so within the attainable returns. One seed: no band.

A run is a directory with config.json ({"config": {...}}) and metrics.jsonl; the seeds of an
(env, algo) group are its runs.
"""

from __future__ import annotations

import functools
import io
import json
import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from norml.algorithms import ALGORITHMS
from norml.config import ConfigError, TrainConfig
from norml.errors import NormlError
from norml.fsutil import writable_dir_problem, write_bytes_atomic, write_text_atomic
from norml.seed_summary import final_held_out, fmt, markdown_table, report_lines, summarize
from norml.statistics import bootstrap_band

DEFAULT_ROLLOUT_COUNTS = (1, 2, 5, 10, 25, 50)
ADVANTAGE_ANGLES = 360  # omega = 0, 1, ..., 359 degrees
MAX_ADVANTAGE_CHECKPOINTS = 8
TRAJECTORIES = 10
POINT_ENVS = ("point-shaped", "point-sparse")
PITCH_ENVS = ("halfcheetah-motor",)
ALGO_ORDER = ("norml", "maml-laf", "maml-offset", "maml", "dr")
COLORS = {
    "norml": "tab:red",
    "maml-laf": "tab:orange",
    "maml-offset": "tab:purple",
    "maml": "tab:blue",
    "dr": "tab:green",
}
BAND = "95 % percentile bootstrap of the mean over seeds (none for one seed)"


class FiguresError(NormlError, ValueError):
    """Runs that cannot be found or read, or an unusable output directory; one line."""


@dataclass
class Run:
    path: Path
    config: TrainConfig
    metrics: list[dict] = field(default_factory=list)

    @property
    def env(self) -> str:
        return self.config.env

    @property
    def algo(self) -> str:
        return self.config.algo

    @property
    def seed(self) -> int:
        return self.config.seed

    @property
    def label(self) -> str:
        return f"{self.algo} seed {self.seed}"


def paper_name(algo: str) -> str:
    return ALGORITHMS[algo].paper_name if algo in ALGORITHMS else algo


def _algo_key(algo: str) -> tuple:
    return (ALGO_ORDER.index(algo) if algo in ALGO_ORDER else len(ALGO_ORDER), algo)


# ---------------------------------------------------------------------------------- reading runs
def load_run(path: str | Path) -> Run:
    """A run directory's config and metrics rows; FiguresError if it cannot be read."""
    path = Path(path)
    try:
        meta = json.loads((path / "config.json").read_text())
    except OSError as exc:
        raise FiguresError(f"run {str(path)!r}: cannot read config.json ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise FiguresError(f"run {str(path)!r}: config.json is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("config"), dict):
        raise FiguresError(f'run {str(path)!r}: config.json has no "config" object')
    try:
        config = TrainConfig.from_dict(meta["config"])
    except (ConfigError, ValueError) as exc:
        raise FiguresError(f"run {str(path)!r}: config.json holds an invalid config ({exc})") from None
    metrics_path = path / "metrics.jsonl"
    try:
        lines = metrics_path.read_text().splitlines()
    except OSError as exc:
        raise FiguresError(f"run {str(path)!r}: cannot read metrics.jsonl ({exc.strerror})") from None
    rows = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):
                break  # a last line cut by a crash: the rows before it stand
            raise FiguresError(f"run {str(path)!r}: metrics.jsonl line {number} is not valid JSON") from None
        if not isinstance(row, dict) or not isinstance(row.get("iteration"), int):
            raise FiguresError(f'run {str(path)!r}: metrics.jsonl line {number} has no integer "iteration"')
        rows.append(row)
    return Run(path, config, rows)


def _is_run(path: Path) -> bool:
    return (path / "config.json").is_file()


def find_runs(paths: list[str | Path]) -> list[Run]:
    """Runs named directly, or found one or two levels below the given folders."""
    found: list[Path] = []
    for given in paths:
        root = Path(given)
        if not root.exists():
            raise FiguresError(f"{str(root)!r} does not exist")
        if not root.is_dir():
            raise FiguresError(f"{str(root)!r} is not a directory")
        if _is_run(root):
            found.append(root)
            continue
        below = []
        for child in sorted(p for p in root.iterdir() if p.is_dir()):
            if _is_run(child):
                below.append(child)
            else:
                below.extend(sorted(g for g in child.iterdir() if g.is_dir() and _is_run(g)))
        if not below:
            raise FiguresError(f"no runs found in {str(root)!r} (no config.json in it or one or two levels below)")
        found.extend(below)
    seen, runs = set(), []
    for path in found:
        key = path.resolve()
        if key not in seen:
            seen.add(key)
            runs.append(load_run(path))
    if not runs:
        raise FiguresError("no runs found")
    return runs


def group_runs(runs: list[Run]) -> dict[tuple[str, str], list[Run]]:
    """(env, algo) -> its runs (the seeds), sorted by seed."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        groups.setdefault((run.env, run.algo), []).append(run)
    return {
        k: sorted(v, key=lambda r: (r.seed, str(r.path)))
        for k, v in sorted(groups.items(), key=lambda kv: (kv[0][0], _algo_key(kv[0][1])))
    }


# ---------------------------------------------------------------------------------- helpers
def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _clean(obj):
    """JSON-safe: NaN/Inf -> null, numpy scalars and arrays -> Python."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return _finite(obj)
    return obj


class _Learners:
    """One MetaLearner (and its compiled functions) per config up to the seed."""

    def __init__(self):
        self._cache: dict[Any, Any] = {}

    def get(self, config: TrainConfig, name: Hashable, build: Callable[[Any], Any] | None):
        from norml.learner import MetaLearner

        key = (config.replace(seed=0), name)
        if key not in self._cache:
            learner_key = (config.replace(seed=0), None)
            if learner_key not in self._cache:
                self._cache[learner_key] = MetaLearner.from_config(config.replace(seed=0))
            learner = self._cache[learner_key]
            self._cache[key] = learner if build is None else build(learner)
        return self._cache[key]

    def learner(self, config: TrainConfig):
        return self.get(config, None, None)


def _jit_evaluate(learner, rollouts: int, tasks):
    """The learner's held-out evaluation adapting from `rollouts` rollouts, jitted."""
    import jax

    return jax.jit(lambda p, key: learner.evaluate(p, tasks, key, rollouts, learner.config.rollouts_per_task))


def _load_checkpoint(run: Run, step: int | None = None):
    """(TrainState, iteration) of a checkpoint (the latest by default); FiguresError if damaged."""
    from norml.training import checkpoint

    try:
        path = (
            checkpoint.latest_dir(run.path)
            if step is None
            else run.path / checkpoint.CHECKPOINT_DIR / checkpoint.step_name(step)
        )
        state, _ = checkpoint.load(path, run.config)
    except checkpoint.CheckpointError as exc:
        raise FiguresError(str(exc)) from None
    return state, int(state.iteration)


def _has_checkpoint(run: Run) -> bool:
    from norml.training import checkpoint

    return (run.path / checkpoint.CHECKPOINT_DIR / checkpoint.LATEST).is_file()


# ---------------------------------------------------------------------------------- data
def _skip(skipped: list[str], report: list[str], figure: str, reason: str) -> None:
    """Record a figure the runs cannot support, in the summary and in report.md."""
    skipped.append(f"{figure}: {reason}")
    report += [f"- skipped: {reason}", ""]


def _first_with_checkpoint(groups: dict[str, list[Run]], algos: tuple[str, ...]) -> dict[str, Run]:
    """algo -> its first run (the lowest seed) that has a checkpoint, for the algos that have one."""
    chosen: dict[str, Run] = {}
    for algo in algos:
        with_checkpoint = [r for r in groups.get(algo, []) if _has_checkpoint(r)]
        if with_checkpoint:
            chosen[algo] = with_checkpoint[0]
    return chosen


def _band(per_seed: list[list[float]]) -> tuple[list[float], list | None, list | None]:
    """Mean over seeds of per_seed [seeds, points] and its 95 % bootstrap band (None for one seed)."""
    if len(per_seed) < 2:
        return [float(v) for v in np.mean(per_seed, axis=0)], None, None
    mean, low, high = bootstrap_band(np.asarray(per_seed, np.float64), 0.95)
    return mean.tolist(), low.tolist(), high.tolist()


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
            "runs": [str(r.path) for r in runs],
            "iterations": iterations,
            "mean": means,
            "band_low": low,
            "band_high": high,
            "per_seed": per_seed,
        }
    return {"figure": "learning_curves", "env": env, "band": BAND, "algorithms": algorithms}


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


def _angle_index(degrees: float) -> int:
    """Index of the angle `degrees` in advantage_data's omega grid."""
    return int(degrees * ADVANTAGE_ANGLES / 360)


def _pick(steps: list[int], most: int) -> list[int]:
    if len(steps) <= most:
        return list(steps)
    index = np.unique(np.round(np.linspace(0, len(steps) - 1, most)).astype(int))
    return [steps[i] for i in index]


def advantage_data(run: Run, learners: _Learners, max_checkpoints: int = MAX_ADVANTAGE_CHECKPOINTS) -> dict:
    """A_psi over omega at (up to `max_checkpoints` of) the run's checkpoints."""
    import jax
    import jax.numpy as jnp

    from norml.training import checkpoint

    learner = learners.learner(run.config)
    degrees = np.arange(ADVANTAGE_ANGLES, dtype=np.float64) * (360.0 / ADVANTAGE_ANGLES)
    transitions = _advantage_inputs(learner.env, jnp.asarray(np.deg2rad(degrees), jnp.float32))
    compute = learners.get(run.config, "advantage", lambda lrn: jax.jit(lambda p, t: lrn.learned_advantages(p, t)))
    available = checkpoint.available(run.path)
    steps = _pick(available, max_checkpoints)
    curves = []
    for step in steps:
        state, iteration = _load_checkpoint(run, step)
        values = np.asarray(jax.device_get(compute(state.params, transitions)), np.float64)
        curves.append(
            {
                "iteration": iteration,
                "advantage": values.tolist(),
                "argmax_deg": float(degrees[int(np.argmax(values))]),
                "a0_minus_a180": float(values[_angle_index(0)] - values[_angle_index(180)]),
                "min": float(values.min()),
                "max": float(values.max()),
            }
        )
    return {
        "run": str(run.path),
        "algo": run.algo,
        "seed": run.seed,
        "env": run.env,
        "omega_deg": degrees.tolist(),
        "state": [0.0, 0.0],
        "task_rotation": 0.0,
        "next_state": np.asarray(transitions.next_observations).tolist(),
        "available_checkpoints": available,
        "checkpoints": curves,
    }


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


def trajectory_data(run: Run, learners: _Learners, seed: int, count: int = TRAJECTORIES) -> dict:
    """`count` rollouts on phi = 0 of the meta-policy, meta + offset (no gradient step) and the
    policy fine-tuned from K = rollouts_per_task rollouts of the meta-policy."""
    import jax
    import jax.numpy as jnp

    from norml.envs.point import GOAL, PointTask
    from norml.rollouts import episode_returns

    state, iteration = _load_checkpoint(run)
    params = state.params
    k = run.config.rollouts_per_task
    tasks = PointTask(jnp.zeros((1,), jnp.float32))

    def build(learner):
        def fn(params, key):
            keys = jax.random.split(key, 4)
            meta = learner.sample(params["policy"], tasks, keys[0], False, count)
            out = {"meta": meta}
            if "offset" in params:
                shifted = jax.tree_util.tree_map(jnp.add, params["policy"], params["offset"])
                out["meta_offset"] = learner.sample(shifted, tasks, keys[1], False, count)
            data = learner.sample(params["policy"], tasks, keys[2], False, k)
            adapted = learner.adapt_tasks(params, data)
            out["fine_tuned"] = learner.sample(adapted, tasks, keys[3], True, count)
            return out

        return jax.jit(fn)

    batches = jax.device_get(learners.get(run.config, "trajectories", build)(params, jax.random.key(seed)))
    panels = {}
    for name in ("meta", "meta_offset", "fine_tuned"):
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
        "run": str(run.path),
        "algo": run.algo,
        "seed": run.seed,
        "env": run.env,
        "iteration": iteration,
        "task_rotation": 0.0,
        "adapt_rollouts": k,
        "panels": panels,
    }


def pitch_data(run: Run, learners: _Learners, seed: int) -> dict:
    """Body pitch (info["pitch"], radians) at every step of the adapted policies' rollouts on the
    held-out tasks (for dr, which does not adapt, its policy's)."""
    import jax

    state, iteration = _load_checkpoint(run)
    c = run.config
    learner = learners.learner(c)
    tasks = learner.env.heldout_tasks(c.eval_tasks)

    def build(learner):
        def fn(params, key):
            k1, k2 = jax.random.split(key)
            data = learner.sample(params["policy"], tasks, k1, False)
            adapted = learner.adapt_tasks(params, data)
            post = learner.sample(adapted, tasks, k2, True)
            return post.info["pitch"], post.valid, post.rewards.sum(-1)

        return jax.jit(fn)

    pitch, valid, returns = jax.device_get(learners.get(c, "pitch", build)(state.params, jax.random.key(seed)))
    values = np.asarray(pitch, np.float64)[np.asarray(valid)]
    return {
        "run": str(run.path),
        "algo": run.algo,
        "seed": run.seed,
        "env": run.env,
        "iteration": iteration,
        "tasks": c.eval_tasks,
        "rollouts_per_task": c.rollouts_per_task,
        "pitch": values.tolist(),
        "mean": float(values.mean()),
        "std": float(values.std()),
        "percentiles": {str(q): float(np.percentile(values, q)) for q in (5, 25, 50, 75, 95)},
        "mean_return": float(np.mean(returns)),
    }


def rollout_count_data(
    env: str, groups: dict[str, list[Run]], learners: _Learners, counts: tuple[int, ...], seed: int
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
            state, iteration = _load_checkpoint(run)
            c = run.config
            tasks = learners.learner(c).env.heldout_tasks(c.eval_tasks)
            post_row, pre_row = [], []
            for k in counts:
                fn = learners.get(c, ("evaluate", k), functools.partial(_jit_evaluate, rollouts=k, tasks=tasks))
                out = jax.device_get(fn(state.params, jax.random.fold_in(jax.random.key(seed), k)))
                post_row.append(float(np.mean(out["post_returns"])))
                pre_row.append(float(np.mean(out["pre_returns"])))
            per_seed_post.append(post_row)
            per_seed_pre.append(pre_row)
            used.append(
                {
                    "run": str(run.path),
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


# ---------------------------------------------------------------------------------- drawing
def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: Path, name: str) -> list[str]:
    plt = _pyplot()
    files = []
    for ext in ("png", "pdf"):
        path = out / f"{name}.{ext}"
        image = io.BytesIO()
        fig.savefig(image, format=ext, dpi=150 if ext == "png" else None, bbox_inches="tight")
        write_bytes_atomic(path, image.getvalue())
        files.append(path.name)
    plt.close(fig)
    return files


def draw_learning_curves(data: dict, out: Path, name: str) -> list[str]:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for algo, d in data["algorithms"].items():
        x, mean = np.asarray(d["iterations"]), np.asarray(d["mean"], float)
        label = f"{d['label']} (n={len(d['seeds'])})" + ("" if d["held_out"] else ", training post_return")
        ax.plot(x, mean, color=COLORS.get(algo), label=label, marker="o" if len(x) < 30 else None, ms=3)
        if d["band_low"] is not None:
            ax.fill_between(x, d["band_low"], d["band_high"], color=COLORS.get(algo), alpha=0.2, linewidth=0)
    ax.set_xlabel("meta-training iteration")
    ax.set_ylabel("post-adaptation return (held-out tasks)")
    ax.set_title(f"{data['env']}: learning curves (mean, 95 % bootstrap band over seeds)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out, name)


def draw_advantage(runs_data: list[dict], env: str, out: Path, name: str) -> list[str]:
    plt = _pyplot()
    n = len(runs_data)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.4 * rows), squeeze=False)
    cmap = plt.get_cmap("viridis")
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    for ax, d in zip(axes.flat, runs_data, strict=False):  # the grid may have spare axes
        # Cartesian, not the paper's polar radius = A: a polar radius cannot show A < 0 truthfully
        ax.axhline(0.0, color="black", lw=0.8)
        for j, c in enumerate(d["checkpoints"]):
            ax.plot(
                d["omega_deg"],
                c["advantage"],
                color=cmap(j / max(len(d["checkpoints"]) - 1, 1)),
                lw=1.3,
                label=f"iter {c['iteration']}",
            )
        ax.set_xlim(0, 360)
        ax.set_xticks(range(0, 361, 90))
        ax.set_xlabel("action angle w (degrees)", fontsize=8)
        ax.set_ylabel("A_psi", fontsize=8)
        ax.set_title(f"{paper_name(d['algo'])}, seed {d['seed']}", fontsize=10)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.suptitle(
        f"{env}: learned advantage A_psi(s=(0,0), a=(cos w, sin w), s')\n"
        "against w on the task phi = 0 (Cartesian; black line: A = 0)",
        fontsize=9,
    )
    # leave the top ~0.55 inch to the two-line suptitle: tight_layout alone lays the first row over it
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.55 / fig.get_figheight()))
    return _save(fig, out, name)


PANEL_TITLES = {"meta": "Meta", "meta_offset": "Meta + Offset", "fine_tuned": "Fine-tuned"}


def draw_trajectories(runs_data: list[dict], env: str, out: Path, name: str) -> list[str]:
    plt = _pyplot()
    from norml.envs.point import BOUND, GOAL

    fig, axes = plt.subplots(len(runs_data), 3, figsize=(10, 3.4 * len(runs_data)), squeeze=False)
    for row, d in zip(axes, runs_data, strict=True):
        for ax, panel in zip(row, ("meta", "meta_offset", "fine_tuned"), strict=True):
            ax.set_xlim(-BOUND, BOUND)
            ax.set_ylim(-BOUND, BOUND)
            ax.set_aspect("equal")
            ax.grid(alpha=0.3)
            what = "NoRML" if d["algo"] == "norml" else f"{paper_name(d['algo'])}"
            ax.set_title(f"{what}: {PANEL_TITLES[panel]}", fontsize=9)
            if panel not in d["panels"]:
                ax.text(0, 0, "no offset", ha="center", va="center", color="gray")
                continue
            for path in d["panels"][panel]["paths"]:
                p = np.asarray(path)
                ax.plot(p[:, 0], p[:, 1], lw=0.9, alpha=0.8, marker=".", ms=2)
            ax.plot(*GOAL, marker="*", color="black", ms=10)
            ax.plot(0, 0, marker="o", color="black", ms=4)
    fig.suptitle(f"{env}: {TRAJECTORIES} rollouts on the task phi = 0", fontsize=11)
    fig.tight_layout()
    return _save(fig, out, name)


def draw_pitch(data: dict, out: Path, name: str) -> list[str]:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    edges = np.asarray(data["bin_edges"])
    for algo, d in data["algorithms"].items():
        label = ("fine-tuned " if algo != "dr" else "") + paper_name(algo)
        ax.hist(
            d["pitch"], bins=edges, density=True, histtype="stepfilled", alpha=0.4, color=COLORS.get(algo), label=label
        )
    ax.set_xlabel("body pitch (rad)")
    ax.set_ylabel("density")
    ax.set_title(f"{data['env']}: pitch distribution")
    ax.legend(fontsize=8)
    return _save(fig, out, name)


def draw_rollout_counts(data: dict, out: Path, name: str) -> list[str]:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    x = np.asarray(data["rollout_counts"])
    for algo, d in data["algorithms"].items():
        mean = np.asarray(d["post_mean"], float)
        band = (
            None
            if d["post_band_low"] is None
            else [mean - np.asarray(d["post_band_low"]), np.asarray(d["post_band_high"]) - mean]
        )
        ax.errorbar(
            x,
            mean,
            yerr=band,
            color=COLORS.get(algo),
            marker="o",
            capsize=3,
            label=f"{d['label']} (n={len(d['seeds'])})",
        )
    ax.set_xscale("log")
    ax.xaxis.set_minor_locator(plt.NullLocator())
    ax.set_xticks(x)
    ax.set_xticklabels([str(k) for k in x])
    ax.set_xlabel("adaptation rollouts K")
    ax.set_ylabel("post-update return (held-out tasks)")
    ax.set_title(f"{data['env']}: post-update return vs rollouts (95 % bootstrap band over seeds)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out, name)


# ---------------------------------------------------------------------------------- the report
def _band_cells(low: list | None, high: list | None, j: int) -> list[str]:
    return ["n/a (one seed)"] * 2 if low is None or high is None else [fmt(low[j]), fmt(high[j])]


def _write_json(out: Path, name: str, data: dict) -> str:
    path = out / f"{name}.json"
    write_text_atomic(path, json.dumps(_clean(data), indent=1) + "\n")
    return path.name


def prepare_out(out: str | Path) -> Path:
    out = Path(out)
    problem = writable_dir_problem(out, "--out")
    if problem:
        raise FiguresError(problem)
    return out


def make_figures(
    paths: list[str | Path],
    out: str | Path,
    rollout_counts: tuple[int, ...] = DEFAULT_ROLLOUT_COUNTS,
    seed: int = 0,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Draw every figure the runs support into `out`; returns {"figures": {name: files}, "skipped": [...]}."""
    log = log or (lambda message: None)
    runs = find_runs(paths)
    out = prepare_out(out)
    groups = group_runs(runs)
    envs = sorted({env for env, _ in groups})
    by_env = {env: {algo: rs for (e, algo), rs in groups.items() if e == env} for env in envs}
    learners = _Learners()
    figures: dict[str, list[str]] = {}
    skipped: list[str] = []
    report = ["# norml figures", "", f"{len(runs)} run(s); evaluation seed {seed}.", ""]
    report += markdown_table(
        ["run", "env", "algo", "seed", "iterations", "last eval_post_return", "checkpoints"],
        [
            [
                f"`{r.path}`",
                r.env,
                r.algo,
                str(r.seed),
                str(r.metrics[-1]["iteration"] if r.metrics else 0),
                fmt((final_held_out(r.metrics) or (None, None))[1]),
                "yes" if _has_checkpoint(r) else "no",
            ]
            for r in runs
        ],
    )
    report.append("")

    # ---- final returns over seeds
    summary = summarize(by_env)
    _write_json(out, "summary", summary)
    report += report_lines(summary, {algo: paper_name(algo) for algo in ALGORITHMS})

    # ---- learning curves
    report += ["## Learning curves (Figs. 3a, 3c, 5b, 6a)", ""]
    for env in envs:
        name = f"learning_curves_{env}"
        data = learning_curve_data(env, by_env[env])
        if not data["algorithms"]:
            skipped.append(f"{name}: no metrics rows in the {env} runs")
            report += [f"- skipped {name}: no metrics rows in the {env} runs", ""]
            continue
        log(f"drawing {name}")
        files = draw_learning_curves(data, out, name) + [_write_json(out, name, data)]
        figures[name] = files
        report += [f"### {env}", "", f"![{name}]({name}.png) (data: `{name}.json`)", ""]
        for algo, d in data["algorithms"].items():
            where = (
                "held-out eval_post_return"
                if d["held_out"]
                else "**training post_return (some seed has no evaluation rows)**"
            )
            report.append(f"{d['label']} ({algo}), seeds {d['seeds']}, {where}:")
            report.append("")
            report += markdown_table(
                ["iteration", "mean", "95 % band low", "95 % band high"],
                [
                    [str(i), fmt(m)] + _band_cells(d["band_low"], d["band_high"], j)
                    for j, (i, m) in enumerate(zip(d["iterations"], d["mean"], strict=True))
                ],
            )
            report.append("")

    # ---- learned advantage
    report += ["## Learned advantage against the action angle (Figs. 3b, 3d; drawn Cartesian, not polar)", ""]
    any_advantage = False
    for env in envs:
        candidates = [r for algo, rs in by_env[env].items() if ALGORITHMS[algo].learned_advantage for r in rs]
        if env not in POINT_ENVS or not candidates:
            continue
        any_advantage = True
        name = f"advantage_{env}"
        usable = [r for r in candidates if _has_checkpoint(r)]
        for r in candidates:
            if r not in usable:
                report.append(f"- {r.label} (`{r.path}`): no checkpoints, left out")
        if not usable:
            skipped.append(f"{name}: no checkpoints in the {env} norml/maml-laf runs")
            report += [f"- skipped {name}: no checkpoints in the {env} norml/maml-laf runs", ""]
            continue
        log(f"drawing {name}")
        runs_data = [advantage_data(r, learners) for r in usable]
        data = {"figure": "advantage", "env": env, "runs": runs_data}
        figures[name] = draw_advantage(runs_data, env, out, name) + [_write_json(out, name, data)]
        report += [
            f"### {env}",
            "",
            f"![{name}]({name}.png) (data: `{name}.json`; A_psi at s = (0, 0), "
            f"a = (cos w, sin w), s' = clip(s + a), for w = 0..359 degrees)",
            "",
        ]
        for d in runs_data:
            if len(d["available_checkpoints"]) < 2:
                report.append(
                    f"- {paper_name(d['algo'])} seed {d['seed']}: only checkpoint(s) {d['available_checkpoints']}; "
                    "train with keep_checkpoints=0 to keep every checkpoint"
                )
            report.append(f"{paper_name(d['algo'])} seed {d['seed']}:")
            report.append("")
            report += markdown_table(
                [
                    "iteration",
                    "A at 0 deg",
                    "A at 90 deg",
                    "A at 180 deg",
                    "A at 270 deg",
                    "argmax (deg)",
                    "A(0 deg) - A(180 deg)",
                    "min",
                    "max",
                ],
                [
                    [str(c["iteration"])]
                    + [fmt(c["advantage"][_angle_index(a)]) for a in (0, 90, 180, 270)]
                    + [fmt(c["argmax_deg"], 0), fmt(c["a0_minus_a180"]), fmt(c["min"]), fmt(c["max"])]
                    for c in d["checkpoints"]
                ],
            )
            report.append("")
    if not any_advantage:
        _skip(skipped, report, "advantage", "no point-agent runs with a learned advantage (norml, maml-laf)")

    # ---- trajectories
    report += ["## Trajectories with and without the offset (Fig. 4)", ""]
    any_trajectories = False
    for env in envs:
        if env not in POINT_ENVS:
            continue
        traced = list(_first_with_checkpoint(by_env[env], ("norml", "maml-laf")).values())
        if not traced:
            continue
        any_trajectories = True
        name = f"trajectories_{env}"
        missing = [a for a in ("norml", "maml-laf") if a not in {r.algo for r in traced}]
        log(f"drawing {name}")
        runs_data = [trajectory_data(r, learners, seed) for r in traced]
        data = {"figure": "trajectories", "env": env, "seed": seed, "runs": runs_data}
        figures[name] = draw_trajectories(runs_data, env, out, name) + [_write_json(out, name, data)]
        report += [
            f"### {env}",
            "",
            f"![{name}]({name}.png) (data: `{name}.json`; {TRAJECTORIES} rollouts each on phi = 0; "
            "fine-tuned from K = rollouts_per_task rollouts of the meta-policy; the lowest seed of each algorithm)",
            "",
        ]
        if missing:
            report += [f"- no {', '.join(missing)} run with checkpoints: that row is missing", ""]
        rows = []
        for d in runs_data:
            for panel, p in d["panels"].items():
                rows.append(
                    [
                        f"{paper_name(d['algo'])} seed {d['seed']} (iter {d['iteration']})",
                        PANEL_TITLES[panel],
                        fmt(float(np.mean(p["returns"]))),
                        fmt(float(np.mean(p["final_distance"]))),
                        fmt(p["final_spread"]),
                    ]
                )
        report += markdown_table(
            ["run", "policy", "mean return", "mean final distance to goal", "spread of final positions"], rows
        )
        report.append("")
    if not any_trajectories:
        _skip(skipped, report, "trajectories", "no point-agent norml or maml-laf runs with checkpoints")

    # ---- cheetah pitch
    report += ["## Half cheetah body pitch, fine-tuned NoRML vs DR (Fig. 6b)", ""]
    any_pitch = False
    for env in envs:
        if env not in PITCH_ENVS:
            continue
        chosen = _first_with_checkpoint(by_env[env], ("norml", "dr"))
        if not chosen:
            continue
        any_pitch = True
        name = f"pitch_{env}"
        log(f"drawing {name}")
        per_algo = {algo: pitch_data(r, learners, seed) for algo, r in chosen.items()}
        lo = min(min(d["pitch"]) for d in per_algo.values())
        hi = max(max(d["pitch"]) for d in per_algo.values())
        edges = np.linspace(lo, hi if hi > lo else lo + 1e-3, 41)
        for d in per_algo.values():
            d["histogram"] = np.histogram(d["pitch"], bins=edges)[0].tolist()
        data = {"figure": "pitch", "env": env, "seed": seed, "bin_edges": edges.tolist(), "algorithms": per_algo}
        figures[name] = draw_pitch(data, out, name) + [_write_json(out, name, data)]
        report += [
            f"### {env}",
            "",
            f'![{name}]({name}.png) (data: `{name}.json`; info["pitch"] at every step of the '
            "adapted policies' rollouts on the held-out tasks; the lowest seed of each algorithm)",
            "",
        ]
        if len(chosen) < 2:
            report += [f"- no {'dr' if 'norml' in chosen else 'norml'} run with checkpoints: one distribution only", ""]
        report += markdown_table(
            ["run", "steps", "mean (rad)", "std (rad)", "5 %", "50 %", "95 %", "mean return"],
            [
                [
                    f"{paper_name(d['algo'])} seed {d['seed']} (iter {d['iteration']})",
                    str(len(d["pitch"])),
                    fmt(d["mean"]),
                    fmt(d["std"]),
                    fmt(d["percentiles"]["5"]),
                    fmt(d["percentiles"]["50"]),
                    fmt(d["percentiles"]["95"]),
                    fmt(d["mean_return"]),
                ]
                for d in per_algo.values()
            ],
        )
        report.append("")
    if not any_pitch:
        _skip(skipped, report, "pitch", "no half-cheetah norml or dr runs with checkpoints")

    # ---- rollout counts
    report += ["## Post-update return against adaptation rollouts, NoRML vs MAML (Fig. 7)", ""]
    any_counts = False
    for env in envs:
        counted = {algo: [r for r in by_env[env].get(algo, []) if _has_checkpoint(r)] for algo in ("norml", "maml")}
        counted = {a: rs for a, rs in counted.items() if rs}
        if not counted:
            continue
        any_counts = True
        name = f"rollout_counts_{env}"
        log(f"drawing {name} (K = {', '.join(map(str, rollout_counts))})")
        data = rollout_count_data(env, counted, learners, tuple(rollout_counts), seed)
        figures[name] = draw_rollout_counts(data, out, name) + [_write_json(out, name, data)]
        report += [
            f"### {env}",
            "",
            f"![{name}]({name}.png) (data: `{name}.json`; latest checkpoints, the run's held-out "
            "tasks, adapted from K rollouts of the meta-policy, scored over rollouts_per_task episodes)",
            "",
        ]
        if len(counted) < 2:
            report += [f"- no {'maml' if 'norml' in counted else 'norml'} run with checkpoints: one curve only", ""]
        for algo, d in data["algorithms"].items():
            report.append(f"{d['label']} ({algo}), seeds {d['seeds']}, band: {d['band']}:")
            report.append("")
            report += markdown_table(
                ["K", "pre-update mean", "post-update mean", "95 % band low", "95 % band high"],
                [
                    [str(k), fmt(p), fmt(m)] + _band_cells(d["post_band_low"], d["post_band_high"], j)
                    for j, (k, p, m) in enumerate(
                        zip(data["rollout_counts"], d["pre_mean"], d["post_mean"], strict=True)
                    )
                ],
            )
            report.append("")
    if not any_counts:
        _skip(skipped, report, "rollout_counts", "no norml or maml runs with checkpoints")

    if skipped:
        report += ["## Skipped", ""] + [f"- {line}" for line in skipped] + [""]
    write_text_atomic(out / "report.md", "\n".join(report))
    return {"out": str(out), "runs": len(runs), "figures": figures, "summary": "summary.json", "skipped": skipped}
