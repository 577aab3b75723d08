"""The adaptation figure: how much of an algorithm's return comes from task-specific adaptation.

For every algorithm that adapts, over its seeds: the held-out returns of DR (one robust policy,
the floor), of the meta-policy before adaptation, of theta + offset alone, after adaptation and
of the oracles (a policy trained with rewards on each held-out task alone, the ceiling), with
the cross-task matrix of its lowest seed beside them. DR and the oracles are drawn where the
runs include them (an experiment's `dr/` and `oracle-<i>/`). The numbers come from
`norml.evaluation` (`cross_task_run`, `heldout_returns`, `adaptation_bounds`,
`adaptation_summary`), at the runs' own K and E, on at most `MAX_TASKS` held-out tasks. The
adaptation data are stochastic (the meta-policy explores); every policy is scored by its mean
action, as a robot would run it, so that no policy is judged by its exploration noise and the
zero action ("standing") is a fair comparison.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from norml.algorithms import ALGORITHMS
from norml.evaluation import adaptation_bounds, adaptation_summary, cross_task_run, heldout_returns
from norml.figures.runs import Run, has_checkpoint, paper_name
from norml.figures.summary import fmt, markdown_table

MAX_TASKS = 10  # the matrix is n x n scored policies
BARS = ("dr", "pre", "offset", "post", "oracle")
BAR_LABELS = {"dr": "DR", "pre": "before", "offset": "offset only", "post": "after", "oracle": "oracle"}


def adapting_groups(groups: dict[str, list[Run]]) -> dict[str, list[Run]]:
    """algo -> its runs with a checkpoint, for the algorithms that adapt (not DR, not oracles)."""
    chosen = {}
    for name, runs in groups.items():
        usable = [r for r in runs if ALGORITHMS[r.algo].adapts and has_checkpoint(r)]
        if usable:
            chosen[name] = usable
    return chosen


def adaptation_data(env: str, groups: dict[str, list[Run]], seed: int) -> dict:
    """The figure's data: per adapting algorithm its seeds' cross-task reports, their bounds
    (where DR and every oracle are present) and the summary over seeds."""
    adapting = adapting_groups(groups)
    dr_runs = [r for r in groups.get("dr", []) if has_checkpoint(r)]
    oracle_runs = [r for name, runs in groups.items() if name.startswith("oracle-") for r in runs if has_checkpoint(r)]
    scored: dict[tuple[Path, int, int], dict] = {}  # the bounds' runs are scored once for all algorithms

    def score(run: Run, n: int, e: int) -> dict:
        if (run.path, n, e) not in scored:
            scored[run.path, n, e] = heldout_returns(run.path, n, e, deterministic=True, seed=seed)
        return scored[run.path, n, e]

    algorithms = {}
    for algo, runs in adapting.items():
        reports = []
        for run in runs:
            n = min(run.config.eval_tasks, MAX_TASKS)
            reports.append(cross_task_run(run.path, num_tasks=n, deterministic=True, seed=seed))
        n, e = reports[0]["heldout_tasks"], reports[0]["score_episodes"]
        bounds = None
        dr = [score(r, n, e) for r in dr_runs]
        have_oracles = {o.config.single_task for o in oracle_runs if o.config.eval_tasks == n} >= set(range(n))
        if dr and have_oracles:
            oracles = [score(r, n, e) for r in oracle_runs if r.config.eval_tasks == n]
            bounds = [adaptation_bounds(report, dr, oracles) for report in reports]
        algorithms[algo] = {
            "label": paper_name(algo),
            "seeds": [r.seed for r in runs],
            "reports": [{**rep, "run_dir": Path(rep["run_dir"]).name} for rep in reports],
            "bounds": bounds,
            "dr_returns": [float(np.mean(b["returns"])) for b in dr],
            "summary": adaptation_summary(reports, bounds),
        }
    return {
        "figure": "adaptation",
        "env": env,
        "seed": seed,
        "dr_seeds": [r.seed for r in dr_runs],
        "oracle_runs": sorted(f"{r.group} seed {r.seed}" for r in oracle_runs),
        "algorithms": algorithms,
    }


def _bar_values(d: dict) -> dict[str, list[float]]:
    """bar -> per-seed values (DR and the oracle from the bounds, the rest from the reports)."""
    values = {
        "pre": [r["pre_return"] for r in d["reports"]],
        "offset": [r["offset_return"] for r in d["reports"] if r["offset_return"] is not None],
        "post": [r["post_return"] for r in d["reports"]],
    }
    values["dr"] = d["dr_returns"]
    if d["bounds"] is not None:
        values["oracle"] = [d["bounds"][0]["oracle_return"]]
    return {bar: values[bar] for bar in BARS if values.get(bar)}


def draw_adaptation(data: dict, out: Path, name: str) -> list[str]:
    """Draw the bars and the cross-task matrix of every algorithm in `data` (`adaptation_data`) as
    `out/name.png` and `.pdf`; returns the file names."""
    from norml.figures.plots import _pyplot, _save

    plt = _pyplot()
    algos = list(data["algorithms"].items())
    fig, axes = plt.subplots(len(algos), 2, figsize=(10, 3.6 * len(algos)), squeeze=False)
    for (_, d), (bars_ax, matrix_ax) in zip(algos, axes, strict=True):
        values = _bar_values(d)
        names = list(values)
        means = [float(np.mean(values[b])) for b in names]
        bars_ax.bar(range(len(names)), means, color=["0.6" if b in ("dr", "oracle") else "tab:red" for b in names])
        for x, b in enumerate(names):
            bars_ax.scatter([x] * len(values[b]), values[b], color="k", s=8, zorder=3)
        bars_ax.set_xticks(range(len(names)), [BAR_LABELS[b] for b in names])
        standing = float(np.mean([r["standing_return"] for r in d["reports"]]))
        bars_ax.axhline(standing, color="k", linestyle="--", linewidth=0.8, label="zero action (standing)")
        bars_ax.legend(fontsize=7)
        bars_ax.set_ylabel("held-out return (mean action)")
        bars_ax.set_title(f"{d['label']}: mean over seeds {d['seeds']} (dots: seeds)", fontsize=9)
        matrix = np.asarray(d["reports"][0]["matrix"])
        n = matrix.shape[0]
        image = matrix_ax.imshow(matrix, cmap="viridis")
        fig.colorbar(image, ax=matrix_ax, fraction=0.046)
        matrix_ax.set_xticks(range(n))
        matrix_ax.set_yticks(range(n))
        if n <= 6:  # few tasks: the numbers themselves
            for i in range(n):
                for j in range(n):
                    matrix_ax.text(j, i, f"{matrix[i, j]:.0f}", ha="center", va="center", color="w", fontsize=8)
        matrix_ax.set_xlabel("acting on held-out task j")
        matrix_ax.set_ylabel("adapted on held-out task i")
        specific = d["summary"]["specificity"]["iqm"]
        matrix_ax.set_title(f"cross-task returns, seed {d['seeds'][0]}; specificity IQM {fmt(specific, 2)}", fontsize=9)
    bounded = any(d["bounds"] is not None for d in data["algorithms"].values())
    fig.suptitle(f"{data['env']}: adaptation" + (" between DR and the oracles" if bounded else ""), fontsize=10)
    fig.tight_layout()
    return _save(fig, out, name)


def _interval_text(entry: dict) -> str:
    if entry["iqm"] is None:
        return "n/a"
    ci = entry["ci95"]
    return fmt(entry["iqm"]) + ("" if ci is None else f" [{fmt(ci[0])}, {fmt(ci[1])}]")


def adaptation_lines(data: dict, name: str) -> list[str]:
    """The report.md section of the adaptation figure `name`: its numbers as markdown lines."""
    lines = [f"### {data['env']}", "", f"![{name}]({name}.png) (data: `{name}.json`)", ""]
    lines += [
        "Specificity: mean diagonal - mean off-diagonal of the cross-task matrix (adapt from task i's "
        "rollouts without reward, act on task j). Gap closed: (post - DR) / (oracle - DR). IQM over seeds "
        "with a 95 % stratified-bootstrap CI.",
        "",
    ]
    if not data["dr_seeds"] or not data["oracle_runs"]:
        lines += ["- no DR run or no oracle for every held-out task: no bounds", ""]
    for algo, d in data["algorithms"].items():
        s = d["summary"]
        rows = [
            ["pre", _interval_text(s["pre_return"])],
            ["offset only", _interval_text(s["offset_return"])],
            ["post", _interval_text(s["post_return"])],
            ["specificity", _interval_text(s["specificity"])],
            ["post - offset only", _interval_text(s["post_minus_offset"])],
        ]
        if d["bounds"] is not None:
            b = d["bounds"][0]
            rows += [
                ["DR (floor)", fmt(b["dr_return"])],
                ["oracle (ceiling)", fmt(b["oracle_return"])],
                ["standing (zero action)", fmt(b["standing_return"])],
                ["gap closed", _interval_text(s["gap_closed"])],
                ["gap closed by the offset alone", _interval_text(s["offset_gap_closed"])],
                ["DR's share of the oracle above standing", fmt(b["dr_share"])],
                ["needs adaptation (DR's share < 0.6)", str(b["needs_adaptation"])],
            ]
        lines += [f"{d['label']} ({algo}), seeds {d['seeds']}:", ""]
        lines += markdown_table(["measure", "IQM [95 % CI] or value"], rows)
        lines.append("")
    return lines
