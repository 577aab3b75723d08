"""Final held-out returns over seeds for report.md and summary.json (used by norml/figures.py).

For every (env, algo) group: each seed's final `eval_post_return` (the last metrics row that
has it), their mean, IQM with a stratified-bootstrap 95 % CI over seeds, the fraction of seeds
that solve the task, and the probability that NoRML's final return beats each other
algorithm's, with its bootstrap CI. A run is anything with `.seed`, `.name` (how reports
name it) and `.metrics` (the rows of metrics.jsonl), so this module needs nothing from figures.py.
"""

from __future__ import annotations

import math
from typing import Any

from norml import statistics

CONFIDENCE = 0.95
BOOTSTRAP_SEED = 0
SOURCE = "eval_post_return"

# A seed solves a task when its final held-out return is >= the threshold; envs without one
# (the half cheetah) get no solve fraction.
SOLVE_THRESHOLDS = {
    "point-sparse": (-2.0, "issue 10's target for the sparse point task"),
    "point-shaped": (
        -1.0,
        "the paper, section 6: with the offset curves reach 'as high as -0.4', without it none above -1",
    ),
    "cartpole-sensor": (495.0, "500 is the maximum return (balanced for all 500 steps)"),
}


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
    """The final held-out returns of one (env, algo) group's runs (its seeds) and their statistics."""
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


def env_summary(env: str, groups: dict[str, list], reference: str = "norml") -> dict:
    """algo -> algorithm_summary, and the probability of improvement of `reference` over every
    other algorithm of the env (CI where both have at least 2 seeds)."""
    threshold, why = SOLVE_THRESHOLDS.get(env, (None, "no threshold defined for this env"))
    algorithms = {algo: algorithm_summary(runs, threshold) for algo, runs in groups.items()}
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
    return {
        "solve_threshold": threshold,
        "threshold_source": why,
        "algorithms": algorithms,
        "probability_of_improvement": improvement,
    }


def summarize(by_env: dict[str, dict[str, list]]) -> dict:
    """The summary.json object: {env: env_summary} plus how the intervals were computed."""
    return {
        "source": f"{SOURCE} of the last metrics.jsonl row that has it, per seed",
        "confidence": CONFIDENCE,
        "bootstrap": {
            "method": "percentile interval; seeds resampled with replacement (stratified bootstrap, one task)",
            "resamples": statistics.DEFAULT_RESAMPLES,
            "seed": BOOTSTRAP_SEED,
        },
        "iqm": "25 % trimmed mean (rliable): floor(n/4) values dropped at each end; the plain mean for n < 4",
        "envs": {env: env_summary(env, groups) for env, groups in by_env.items()},
    }


def _ci_text(ci: list[float] | None) -> str:
    return "n/a (fewer than 2 seeds)" if ci is None else f"[{fmt(ci[0])}, {fmt(ci[1])}]"


def report_lines(summary: dict, label: dict[str, str]) -> list[str]:
    """report.md's section on final returns; `label` maps algo -> its name in the paper."""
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
        threshold = e["solve_threshold"]
        lines += [
            f"Solved: final return >= {threshold} ({e['threshold_source']})."
            if threshold is not None
            else f"No solve threshold ({e['threshold_source']}).",
            "",
        ]
        rows, stat_rows = [], []
        for algo, d in e["algorithms"].items():
            solved = d["solved"] or [None] * len(d["seeds"])
            for seed, iteration, value, ok in zip(
                d["seeds"], d["iterations"], d["final_eval_post_return"], solved, strict=True
            ):
                rows.append(
                    [
                        label.get(algo, algo),
                        str(seed),
                        str(iteration),
                        fmt(value),
                        "n/a" if ok is None else ("yes" if ok else "no"),
                    ]
                )
            for skipped in d["left_out"]:
                rows.append([label.get(algo, algo), str(skipped["seed"]), "-", "left out: " + skipped["reason"], "-"])
            stat_rows.append(
                [
                    label.get(algo, algo),
                    str(len(d["seeds"])),
                    fmt(d["mean"]),
                    fmt(d["iqm"]),
                    _ci_text(d["iqm_ci95"]),
                    fmt(d["solve_fraction"], 2),
                ]
            )
            if len(set(d["iterations"])) > 1:
                lines += [
                    f"- {label.get(algo, algo)}: the seeds' final evaluations are at different iterations "
                    f"{d['iterations']}",
                    "",
                ]
        lines += markdown_table(["algorithm", "seed", "iteration", "final eval_post_return", "solved"], rows) + [""]
        lines += markdown_table(["algorithm", "seeds", "mean", "IQM", "IQM 95 % CI", "solve fraction"], stat_rows) + [
            ""
        ]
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
