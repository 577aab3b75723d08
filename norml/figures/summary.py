"""Final held-out returns over seeds for report.md and summary.json (used by norml.figures).

For every (env, algo) group: each seed's final `eval_post_return` (the last metrics row that
has it), their mean, IQM with a stratified-bootstrap 95 % CI over seeds, and the probability
that NoRML's final return beats each other algorithm's, with its bootstrap CI. Given solve
thresholds (env -> (threshold, why); `make_figures`' `solve_thresholds`), it adds the fraction of
seeds that solve each env's task. A run is anything with `.seed`, `.name` (how reports name it)
and `.metrics` (the rows of metrics.jsonl), so this module needs nothing else of norml.figures.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from norml import statistics

CONFIDENCE = 0.95
BOOTSTRAP_SEED = 0
SOURCE = "eval_post_return"
NO_THRESHOLD = "no threshold defined for this env"

SolveThresholds = Mapping[str, tuple[float, str]]  # env -> (the final return that solves it, where it comes from)


def fmt(x, digits: int = 3) -> str:
    """`x` with `digits` decimals; "n/a" for None or a non-finite float."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}f}"


def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    """The lines of a markdown table: the header, its rule and one line per row of cells."""
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def final_held_out(metrics: list[dict]) -> tuple[int, float] | None:
    """(iteration, eval_post_return) of the last row that has eval_post_return; None if no row
    has it. A null (non-finite) value comes back as nan."""
    for row in reversed(metrics):
        if SOURCE in row:
            value = row[SOURCE]
            return row["iteration"], float(value) if isinstance(value, (int, float)) else math.nan
    return None


def _interval(ci: statistics.Interval | None) -> list[float] | None:
    return None if ci is None else [ci.low, ci.high]


def algorithm_summary(runs: list, threshold: float | None) -> dict:
    """The final held-out returns of one (env, algo) group's runs (its seeds) and their statistics;
    `solved` and `solve_fraction` stay None without a `threshold`."""
    seeds, paths, iterations, finals, left_out = [], [], [], [], []
    for run in runs:
        final = final_held_out(run.metrics)
        if final is None or not math.isfinite(final[1]):
            left_out.append(
                {
                    "run": run.name,
                    "seed": run.seed,
                    "reason": "no held-out evaluation rows" if final is None else "non-finite final eval_post_return",
                }
            )
            continue
        seeds.append(run.seed)
        paths.append(run.name)
        iterations.append(final[0])
        finals.append(final[1])
    out: dict[str, Any] = {
        "seeds": seeds,
        "runs": paths,
        "iterations": iterations,
        "final_eval_post_return": finals,
        "left_out": left_out,
        "mean": None,
        "iqm": None,
        "iqm_ci95": None,
        "solved": None,
        "solve_fraction": None,
    }
    if finals:
        out["mean"] = sum(finals) / len(finals)
        out["iqm"] = statistics.interquartile_mean(finals)
        if len(finals) >= 2:
            out["iqm_ci95"] = _interval(statistics.interquartile_mean_ci(finals, CONFIDENCE, seed=BOOTSTRAP_SEED))
        if threshold is not None:
            out["solved"] = [value >= threshold for value in finals]
            out["solve_fraction"] = statistics.solve_fraction(finals, threshold)
    return out


def env_summary(
    env: str, groups: dict[str, list], solve_thresholds: SolveThresholds | None = None, reference: str = "norml"
) -> dict:
    """algo -> algorithm_summary, and the probability of improvement of `reference` over every
    other algorithm of the env (CI where both have at least 2 seeds). With `solve_thresholds`
    (env -> (threshold, why)) it also holds the env's `solve_threshold` and `threshold_source`
    (None and NO_THRESHOLD for an env the mapping lacks); without, neither key."""
    threshold: float | None = None
    if solve_thresholds is not None:
        threshold, why = solve_thresholds.get(env, (None, NO_THRESHOLD))
    algorithms = {algo: algorithm_summary(runs, threshold) for algo, runs in groups.items()}
    if solve_thresholds is None:  # nothing solves or fails: no solve columns at all
        for d in algorithms.values():
            del d["solved"], d["solve_fraction"]
    improvement = {}
    x = algorithms.get(reference, {}).get("final_eval_post_return")
    for algo, d in algorithms.items():
        y = d["final_eval_post_return"]
        if algo == reference or not x or not y:
            continue
        ci = None
        if len(x) >= 2 and len(y) >= 2:
            ci = statistics.probability_of_improvement_ci(x, y, CONFIDENCE, seed=BOOTSTRAP_SEED)
        improvement[algo] = {
            "x": reference,
            "y": algo,
            "estimate": statistics.probability_of_improvement(x, y),
            "ci95": _interval(ci),
        }
    summary: dict[str, Any] = {}
    if solve_thresholds is not None:
        summary.update(solve_threshold=threshold, threshold_source=why)
    return summary | {"algorithms": algorithms, "probability_of_improvement": improvement}


def summarize(by_env: dict[str, dict[str, list]], solve_thresholds: SolveThresholds | None = None) -> dict:
    """The summary.json object: {env: env_summary} plus how the intervals were computed;
    `solve_thresholds` as in `env_summary`."""
    return {
        "source": f"{SOURCE} of the last metrics.jsonl row that has it, per seed",
        "confidence": CONFIDENCE,
        "bootstrap": {
            "method": "percentile interval; seeds resampled with replacement (stratified bootstrap, one task)",
            "resamples": statistics.DEFAULT_RESAMPLES,
            "seed": BOOTSTRAP_SEED,
        },
        "iqm": "25 % trimmed mean (rliable): floor(n/4) values dropped at each end; the plain mean for n < 4",
        "envs": {env: env_summary(env, groups, solve_thresholds) for env, groups in by_env.items()},
    }


def _ci_text(ci: list[float] | None) -> str:
    return "n/a (fewer than 2 seeds)" if ci is None else f"[{fmt(ci[0])}, {fmt(ci[1])}]"


def report_lines(summary: dict, label: dict[str, str]) -> list[str]:
    """report.md's section on final returns of `summary` (from `summarize`), with solve columns
    where it has solve thresholds; `label` maps algo -> its name in the report."""
    lines = [
        "## Final held-out return per seed",
        "",
        f"The {summary['source']}. IQM: {summary['iqm']}. 95 % CIs: {summary['bootstrap']['method']}, "
        f"{summary['bootstrap']['resamples']} resamples (seed {summary['bootstrap']['seed']}). "
        "P(X > Y): the chance that a seed of X ends above a seed of Y, ties counted half. "
        "With 2-3 seeds a bootstrap interval takes few distinct values and understates the uncertainty. "
        "The same numbers are in `summary.json`.",
        "",
    ]
    for env, e in summary["envs"].items():
        lines += [f"### {env}", ""]
        solving = "solve_threshold" in e  # summarize was given solve thresholds
        if solving:
            threshold = e["solve_threshold"]
            lines += [
                f"Solved: final return >= {threshold} ({e['threshold_source']})."
                if threshold is not None
                else f"No solve threshold ({e['threshold_source']}).",
                "",
            ]
        rows, stat_rows = [], []
        for algo, d in e["algorithms"].items():
            name = label.get(algo, algo)
            solved = d.get("solved") or [None] * len(d["seeds"])
            for seed, iteration, value, ok in zip(
                d["seeds"], d["iterations"], d["final_eval_post_return"], solved, strict=True
            ):
                row = [name, str(seed), str(iteration), fmt(value)]
                rows.append(row + ["n/a" if ok is None else ("yes" if ok else "no")] if solving else row)
            for skipped in d["left_out"]:
                row = [name, str(skipped["seed"]), "-", "left out: " + skipped["reason"]]
                rows.append(row + ["-"] if solving else row)
            stats = [name, str(len(d["seeds"])), fmt(d["mean"]), fmt(d["iqm"]), _ci_text(d["iqm_ci95"])]
            stat_rows.append(stats + [fmt(d["solve_fraction"], 2)] if solving else stats)
            if len(set(d["iterations"])) > 1:
                lines += [f"- {name}: the seeds' final evaluations are at different iterations {d['iterations']}", ""]
        seed_header = ["algorithm", "seed", "iteration", "final eval_post_return"]
        stat_header = ["algorithm", "seeds", "mean", "IQM", "IQM 95 % CI"]
        lines += markdown_table(seed_header + ["solved"] if solving else seed_header, rows) + [""]
        lines += markdown_table(stat_header + ["solve fraction"] if solving else stat_header, stat_rows) + [""]
        if e["probability_of_improvement"]:
            lines += markdown_table(
                ["X vs Y", "P(X > Y)", "95 % CI"],
                [
                    [
                        f"{label.get(p['x'], p['x'])} vs {label.get(p['y'], p['y'])}",
                        fmt(p["estimate"]),
                        _ci_text(p["ci95"]),
                    ]
                    for p in e["probability_of_improvement"].values()
                ],
            ) + [""]
    return lines
