"""The paper's section-6 claims (`CLAIMS`), each a check on `Results` by the decision rules of
norml_paper/claims/__init__.py, and the markdown table `norml claims` prints or writes into the docs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from norml import statistics
from norml.figures import Run
from norml.figures.summary import fmt, markdown_table
from norml.fsutil import write_text_atomic
from norml_paper.claims.measure import (
    BEGIN,
    END,
    FAILS,
    HOLDS,
    INCONCLUSIVE,
    NOT_RUN,
    Results,
    Verdict,
    compare,
    describe,
    finals,
    finished,
    first_solved,
)
from norml_paper.figures import SOLVE_THRESHOLDS


def _faster(runs_x, runs_y, threshold) -> tuple[str, str]:
    # earlier is better: compare the negated first-solve iterations
    x = [-first_solved(r, threshold) for r in finished(runs_x)]
    y = [-first_solved(r, threshold) for r in finished(runs_y)]
    text, status = compare(x, y)

    def iqm(v):
        return fmt(-statistics.interquartile_mean(v), 0) if v else "n/a"

    return f"first iteration >= {threshold:g}: IQM {iqm(x)} vs {iqm(y)}; {text}", status


# ---------------------------------------------------------------------------------- the claims
def _need(results: Results, experiment: str, algos: tuple[str, ...]) -> dict[str, list[Run]] | None:
    runs = results.runs(experiment)
    return runs if all(finals(runs.get(a, [])) for a in algos) else None


def _above(experiment, env, x, y):
    def check(results):
        runs = _need(results, experiment, (x, y))
        if runs is None:
            return "", NOT_RUN
        threshold = SOLVE_THRESHOLDS.get(env, (None,))[0]
        fx, fy = finals(runs[x]), finals(runs[y])
        text, status = compare(fx, fy)
        return f"{x}: {describe(fx, threshold)}; {y}: {describe(fy, threshold)}; {text}", status

    return check


def _faster_than(experiment, env, x, y):
    def check(results):
        runs = _need(results, experiment, (x, y))
        if runs is None:
            return "", NOT_RUN
        return _faster(runs[x], runs[y], SOLVE_THRESHOLDS[env][0])

    return check


def _solve_fraction(experiment, env, algo, solves: bool):
    def check(results):
        runs = _need(results, experiment, (algo,))
        if runs is None:
            return "", NOT_RUN
        threshold = SOLVE_THRESHOLDS[env][0]
        values = finals(runs[algo])
        fraction = statistics.solve_fraction(values, threshold)
        ok = fraction >= 0.8 if solves else fraction <= 0.2
        return f"{algo}: {describe(values, threshold)}", HOLDS if ok else FAILS

    return check


def _offset_levels(results):
    """Point-shaped: with the offset up to about -0.4; without it (maml, maml-laf) none above -1."""
    runs = _need(results, "fig3a", ("norml", "maml-offset", "maml", "maml-laf"))
    if runs is None:
        return "", NOT_RUN
    parts, ok = [], True
    for algo in ("norml", "maml-offset", "maml", "maml-laf"):
        values = finals(runs[algo])
        parts.append(f"{algo}: {describe(values, -1.0)}")
        above = statistics.interquartile_mean(values) > -1.0
        ok &= above if algo in ("norml", "maml-offset") else not above
    return "; ".join(parts), HOLDS if ok else FAILS


def _advantage_peak(experiment, env):
    """The final A_psi of every NoRML seed peaks within 45 degrees of 0 and A(0) > A(180)."""

    def check(results):
        data = results.figure(experiment, f"advantage_{env}")
        curves = [r for r in (data or {}).get("runs", []) if r.get("algo") == "norml" and r.get("checkpoints")]
        if not curves:
            return "", NOT_RUN
        last = [r["checkpoints"][-1] for r in curves]
        angles = [((c["argmax_deg"] + 180.0) % 360.0) - 180.0 for c in last]
        near = sum(abs(a) <= 45.0 for a in angles)
        positive = sum(c["a0_minus_a180"] > 0 for c in last)
        text = (
            f"{len(last)} seeds: argmax {', '.join(f'{a:.0f}' for a in angles)} deg (within 45 deg of 0: {near}); "
            f"A(0)-A(180) > 0 in {positive}"
        )
        return text, HOLDS if near == positive == len(last) else FAILS if 2 * near < len(last) else INCONCLUSIVE

    return check


def _offset_trajectories(results):
    """Fig. 4: fine-tuned rollouts are more consistent; with the offset more still."""
    data = results.figure("fig4", "trajectories_point-shaped")
    panels = {r["algo"]: r["panels"] for r in (data or {}).get("runs", []) if "panels" in r}
    if not {"norml", "maml-laf"} <= set(panels):
        return "", NOT_RUN
    spread = {a: {k: v["final_spread"] for k, v in p.items()} for a, p in panels.items()}
    n, w = spread["norml"], spread["maml-laf"]
    ok = n["fine_tuned"] < n["meta"] and w["fine_tuned"] < w["meta"] and n["fine_tuned"] < w["fine_tuned"]
    text = (
        f"spread of final positions, meta -> fine-tuned: NoRML {n['meta']:.3f} -> {n['fine_tuned']:.3f}, "
        f"w/o offset {w['meta']:.3f} -> {w['fine_tuned']:.3f} (seed 0)"
    )
    return text, HOLDS if ok else FAILS


def _pitch(results):
    """Fig. 6b: DR reaches a similar return (within 10 %) with a wider pitch distribution (a larger
    standard deviation of the pitch over the evaluation's steps) than fine-tuned NoRML."""
    data = results.figure("fig6b", "pitch_halfcheetah-motor")
    runs = (data or {}).get("algorithms", {})
    if not {"norml", "dr"} <= set(runs):
        return "", NOT_RUN
    n, d = runs["norml"], runs["dr"]
    similar = abs(d["mean_return"] - n["mean_return"]) <= 0.1 * abs(n["mean_return"])  # "a similar return"
    text = (
        f"pitch std NoRML {n['std']:.3f} vs DR {d['std']:.3f} rad; return {n['mean_return']:.0f} vs "
        f"{d['mean_return']:.0f}, {'within' if similar else 'not within'} 10 % "
        f"(iteration {n['iteration']} / {d['iteration']}, seed {n['seed']})"
    )
    return text, HOLDS if n["std"] < d["std"] and similar else FAILS


def _rollouts(results):
    """Fig. 7: NoRML adapts from 1 rollout (>= 90 % of its best K's return); MAML needs >= 5."""
    data = results.figure("fig7", "rollout_counts_halfcheetah-motor")
    algos = (data or {}).get("algorithms", {})
    if not {"norml", "maml"} <= set(algos):
        return "", NOT_RUN
    counts = data["rollout_counts"]
    parts, ok = [], True
    for algo, wants_one in (("norml", True), ("maml", False)):
        post = dict(zip(counts, algos[algo]["post_mean"], strict=False))
        best = max(post.values())
        enough = [k for k in counts if post[k] >= 0.9 * best] if best > 0 else []
        fewest = min(enough) if enough else None
        parts.append(
            f"{algo}: "
            + ", ".join(f"K={k}: {post[k]:.0f}" for k in counts)
            + f" (fewest K within 90 % of best: {fewest})"
        )
        ok &= (fewest == 1) if wants_one else (fewest is not None and fewest >= 5)
    return "; ".join(parts), HOLDS if ok else FAILS


def _cheetah_speed(results):
    """Fig. 6a: NoRML beats MAML in speed (mean of the held-out curve) and final return."""
    runs = _need(results, "fig6a", ("norml", "maml")) or _need(results, "fig7", ("norml", "maml"))
    if runs is None:
        return "", NOT_RUN
    norml, maml = finished(runs["norml"]), finished(runs["maml"])

    def area(r):
        return float(np.mean([row["eval_post_return"] for row in r.metrics if "eval_post_return" in row]))

    if len(norml) < 2 or len(maml) < 2:  # no interval: every NoRML seed must beat every MAML seed
        fx, fy = finals(norml), finals(maml)
        ax, ay = [area(r) for r in norml], [area(r) for r in maml]
        status = HOLDS if min(fx) > max(fy) and min(ax) > max(ay) else FAILS
        return (
            f"{len(norml)} vs {len(maml)} seed(s): final {' / '.join(fmt(v, 0) for v in fx)} vs "
            f"{' / '.join(fmt(v, 0) for v in fy)}, mean of the held-out curve {' / '.join(f'{v:.0f}' for v in ax)} vs "
            f"{' / '.join(f'{v:.0f}' for v in ay)} (too few seeds for a CI)"
        ), status
    final_text, final_status = compare(finals(norml), finals(maml))
    speed_text, speed_status = compare([area(r) for r in norml], [area(r) for r in maml])
    return (
        f"final {final_text}; curve mean {speed_text}",
        HOLDS if final_status == speed_status == HOLDS else final_status,
    )


Check = Callable[[Results], tuple[str, str]]
CLAIMS: tuple[tuple[str, str, str, str, Check], ...] = (
    (
        (
            "NoRML with offset ends above MAML on the shaped point task",
            "6.3, Fig. 3a",
            "NoRML about -0.4, MAML below -1",
            "fig3a",
            _above("fig3a", "point-shaped", "norml", "maml"),
        ),
        (
            "With the offset up to about -0.4; without it (MAML, NoRML w/o offset) none above -1",
            "6.3, Fig. 3a",
            "as high as -0.4 with, none above -1 without",
            "fig3a",
            _offset_levels,
        ),
        (
            "A_psi peaks toward the goal (0 deg), shaped reward",
            "6.2, Fig. 3b",
            "bell shape peaked around 0 deg",
            "fig3a",
            _advantage_peak("fig3a", "point-shaped"),
        ),
        (
            "NoRML adapts on the sparse point task",
            "6.2, Fig. 3c",
            "NoRML converges; the issue's bar: >= -2.0",
            "fig3c",
            _solve_fraction("fig3c", "point-sparse", "norml", solves=True),
        ),
        (
            "MAML degrades dramatically with sparse rewards: NoRML ends above it",
            "6.2, Fig. 3c",
            "MAML far below NoRML",
            "fig3c",
            _above("fig3c", "point-sparse", "norml", "maml"),
        ),
        (
            "A_psi peaks around 0 deg with sparse rewards too",
            "6.2, Fig. 3d",
            "similar shape, peak around 0 deg",
            "fig3c",
            _advantage_peak("fig3c", "point-sparse"),
        ),
        (
            "Fine-tuned rollouts are consistent; the offset reduces variance further",
            "6.3, Fig. 4",
            "meta-policies explore, fine-tuned go straight, tighter with offset",
            "fig4",
            _offset_trajectories,
        ),
    )
    + tuple(
        claim
        for experiment, setting in (("fig5b", "presets"), ("fig5b-reference", "reference observation"))
        for claim in (
            (
                f"DR cannot solve cartpole ({setting})",
                "7.1, Fig. 5b",
                "DR stays far below 500",
                experiment,
                _solve_fraction(experiment, "cartpole-sensor", "dr", solves=False),
            ),
            (
                f"NoRML and MAML both reach 500 ({setting})",
                "7.1, Fig. 5b",
                "both converge to 500",
                experiment,
                lambda r, e=experiment: _both(r, e),
            ),
            (
                f"NoRML converges faster than MAML ({setting})",
                "7.1, Fig. 5b",
                "NoRML first",
                experiment,
                _faster_than(experiment, "cartpole-sensor", "norml", "maml"),
            ),
            (
                f"Without the offset NoRML does not reach a high return ({setting})",
                "7.1, Fig. 5b",
                "NoRML w/o offset stays low",
                experiment,
                _solve_fraction(experiment, "cartpole-sensor", "maml-laf", solves=False),
            ),
            (
                f"Without the learned advantage convergence is slower ({setting})",
                "7.1, Fig. 5b",
                "NoRML w/o LAF converges later than NoRML",
                experiment,
                _faster_than(experiment, "cartpole-sensor", "norml", "maml-offset"),
            ),
        )
    )
    + (
        (
            "DR with the table's hyperparameters cannot solve cartpole",
            "7.1, Fig. 5b",
            "DR stays far below 500",
            "fig5b-dr-table",
            _solve_fraction("fig5b-dr-table", "cartpole-sensor", "dr", solves=False),
        ),
        (
            "NoRML beats MAML in speed and final return on the half cheetah",
            "7.2, Fig. 6a",
            "MAML struggles to adapt",
            "fig6a (or fig7)",
            _cheetah_speed,
        ),
        (
            "DR's cheetah gait pitches more than fine-tuned NoRML's",
            "7.2, Fig. 6b",
            "similar return, wider pitch distribution",
            "fig6b",
            _pitch,
        ),
        (
            "NoRML adapts from one rollout, MAML needs five or more",
            "7.2, Fig. 7",
            "NoRML K = 1 suffices; MAML K >= 5",
            "fig7",
            _rollouts,
        ),
    )
)


# ---------------------------------------------------------------------------------- beyond the paper
# (results folder, family, what the folder changes, for the claim's name): each folder's NoRML
# against its DR and oracles, by the rules its plan fixed before the runs
ADAPTATION_SETTINGS = (
    ("hopper-reverse", "hopper-reverse", ""),
    ("walker-reverse", "walker-reverse", ""),
    ("hopper-reverse-300", "hopper-reverse", " (300 iterations)"),
    ("hopper-reverse-alpha1", "hopper-reverse", " (300 iterations, alpha 1.0)"),
    ("walker-reverse-alpha1", "walker-reverse", " (300 iterations, alpha 1.0)"),
    ("hopper-swap-bounds", "hopper-swap", " (100 iterations, 3 seeds)"),
)


def _adaptation(results, folder, family) -> dict | None:
    """The adaptation figure's data of NoRML on `family` in `folder`, or None where it is not there."""
    data = results.figure(folder, f"adaptation_{family}")
    return (data or {}).get("algorithms", {}).get("norml")


def _needs_adaptation(folder, family):
    def check(results):
        norml = _adaptation(results, folder, family)
        if norml is None or norml["bounds"] is None:
            return "", NOT_RUN
        b = norml["bounds"][0]
        text = (
            f"DR {fmt(b['dr_return'], 1)}, oracle {fmt(b['oracle_return'], 1)}, standing "
            f"{fmt(b['standing_return'], 1)}: DR earns {fmt(100 * b['dr_share'], 0)} % of the oracle above standing"
        )
        return text, HOLDS if b["needs_adaptation"] else FAILS

    return check


def _above_zero(folder, family, measure, what):
    def check(results):
        norml = _adaptation(results, folder, family)
        if norml is None:
            return "", NOT_RUN
        entry = norml["summary"][measure]
        seeds = norml["summary"]["seeds"]
        if entry["ci95"] is None:
            return f"{what} {fmt(entry['iqm'], 1)}, {len(seeds)} seed(s): too few for a CI", INCONCLUSIVE
        low, high = entry["ci95"]
        status = HOLDS if low > 0 else FAILS if high < 0 else INCONCLUSIVE
        values = " / ".join(fmt(v, 1) for v in entry["values"])
        return f"{what} IQM {fmt(entry['iqm'], 1)} [{fmt(low, 1)}, {fmt(high, 1)}], seeds {seeds} ({values})", status

    return check


def _closes_half(folder, family):
    def check(results):
        norml = _adaptation(results, folder, family)
        if norml is None or norml["bounds"] is None:
            return "", NOT_RUN
        entry = norml["summary"]["gap_closed"]
        ci = entry["ci95"]
        values = " / ".join(fmt(v, 2) for v in entry["values"])
        text = f"gap closed IQM {fmt(entry['iqm'], 2)}" + ("" if ci is None else f" [{fmt(ci[0], 2)}, {fmt(ci[1], 2)}]")
        text += f", seeds {norml['summary']['seeds']} ({values})"
        if entry["iqm"] >= 0.5:
            return text, HOLDS
        return text, FAILS if ci is not None and ci[1] < 0.5 else INCONCLUSIVE

    return check


def _reliable_on_fresh_seeds(experiment, algo, bar: float, floor: float | None, seeds: int):
    """At least `seeds - 1` of `seeds` finished seeds end at `bar` or above, and none below
    `floor` (None: no floor)."""

    def check(results):
        runs = _need(results, experiment, (algo,))
        if runs is None:
            return "", NOT_RUN
        values = finals(runs[algo])
        if len(values) < seeds:
            return f"{algo}: {describe(values)}; {seeds} seeds needed", INCONCLUSIVE
        above = sum(v >= bar for v in values)
        below = 0 if floor is None else sum(v < floor for v in values)
        iqm = statistics.interquartile_mean_ci(values, seed=0)
        text = (
            f"{algo}: IQM {fmt(iqm.estimate, 2)} [{fmt(iqm.low, 2)}, {fmt(iqm.high, 2)}], {len(values)} seeds "
            f"({' / '.join(fmt(v, 2) for v in values)}); {above} at >= {bar:g}"
        )
        text += "" if floor is None else f", {below} below {floor:g}"
        return text, HOLDS if above >= len(values) - 1 and below == 0 else FAILS

    return check


def _oracle_ceiling(experiment, bar: float, runs_per_configuration: int):
    """The better configuration's IQM of oracle finals (folders CONFIG-TASK) is `bar` or above."""

    def check(results):
        by_configuration: dict[str, list[float]] = {}
        for group in results.runs(experiment).values():
            for run in group:
                configuration = run.path.parent.name.rsplit("-", 1)[0]
                by_configuration.setdefault(configuration, []).extend(finals([run]))
        if not by_configuration:
            return "", NOT_RUN
        parts, best = [], -math.inf
        for configuration, values in sorted(by_configuration.items()):
            parts.append(f"{configuration}: {describe(values, unit='runs')}")
            if len(values) < runs_per_configuration:
                return "; ".join(parts) + f"; {runs_per_configuration} runs each needed", INCONCLUSIVE
            best = max(best, statistics.interquartile_mean(values))
        text = "; ".join(parts) + f"; ceiling {fmt(best, 1)}"
        return text, HOLDS if best >= bar else FAILS

    return check


RELIABILITY_CLAIMS: tuple[tuple[str, str, str, str, Check], ...] = (
    (
        "NoRML is reliable on the sparse point task: 9 of 10 fresh seeds at >= -2.5, none below -5",
        "beyond the paper",
        "-",
        "point-sparse-fresh",
        _reliable_on_fresh_seeds("point-sparse-fresh", "norml", bar=-2.5, floor=-5.0, seeds=10),
    ),
    (
        "NoRML adapts on the velocity-less cartpole with Meta-SGD from alpha 0.1: 4 of 5 seeds at >= 450",
        "beyond the paper",
        "-",
        "cartpole-reference-alpha",
        _reliable_on_fresh_seeds("cartpole-reference-alpha", "norml", bar=450.0, floor=None, seeds=5),
    ),
    (
        "NoRML adapts on the velocity-less cartpole with alpha from 0.1 over 2000 iterations: 4 of 5 seeds at >= 450",
        "beyond the paper",
        "-",
        "cartpole-reference-2000",
        _reliable_on_fresh_seeds("cartpole-reference-2000", "norml", bar=450.0, floor=None, seeds=5),
    ),
    (
        "NoRML adapts on the velocity-less cartpole with a discount of 0.99: 4 of 5 seeds at >= 450",
        "beyond the paper",
        "-",
        "cartpole-discount",
        _reliable_on_fresh_seeds("cartpole-discount", "norml", bar=450.0, floor=None, seeds=5),
    ),
    (
        "On the velocity-less cartpole a policy trained with rewards on one task (an oracle) ends at >= 450",
        "beyond the paper",
        "-",
        "cartpole-reference-ceiling",
        _oracle_ceiling("cartpole-reference-ceiling", bar=450.0, runs_per_configuration=6),
    ),
)


ADAPTATION_CLAIMS: tuple[tuple[str, str, str, str, Check], ...] = tuple(
    claim
    for folder, family, setting in ADAPTATION_SETTINGS
    for claim in (
        (
            f"One robust policy cannot do the {family} tasks{setting}",
            "beyond the paper",
            "-",
            folder,
            _needs_adaptation(folder, family),
        ),
        (
            f"NoRML's reward-free adaptation is task-specific on {family}{setting}",
            "beyond the paper",
            "-",
            folder,
            _above_zero(folder, family, "specificity", "specificity"),
        ),
        (
            f"NoRML's inner step adds to the offset on {family}{setting}",
            "beyond the paper",
            "-",
            folder,
            _above_zero(folder, family, "post_minus_offset", "post - offset only"),
        ),
        (
            f"NoRML closes half the DR-to-oracle gap on {family}{setting}",
            "beyond the paper",
            "-",
            folder,
            _closes_half(folder, family),
        ),
    )
)


def _both(results, experiment):
    runs = _need(results, experiment, ("norml", "maml"))
    if runs is None:
        return "", NOT_RUN
    parts, ok = [], True
    for algo in ("norml", "maml"):
        values = finals(runs[algo])
        parts.append(f"{algo}: {describe(values, 495.0)}")
        ok &= statistics.solve_fraction(values, 495.0) >= 0.8
    return "; ".join(parts), HOLDS if ok else FAILS


def claims_table(results_root: str | Path) -> list[Verdict]:
    """One Verdict per claim (the paper's, then those beyond it), measured on `results_root`."""
    results = Results(results_root)
    verdicts = []
    for claim, where, paper, setting, check in CLAIMS + RELIABILITY_CLAIMS + ADAPTATION_CLAIMS:
        result, status = check(results)
        verdicts.append(Verdict(claim, where, paper, setting, result or "-", status))
    return verdicts


def markdown(verdicts: list[Verdict]) -> list[str]:
    """The claims table's lines, one row per verdict: what `norml claims` prints and writes."""
    rows = [[v.claim, v.where, v.paper, f"`{v.setting}`", v.result, f"**{v.status}**"] for v in verdicts]
    return markdown_table(
        ["claim", "paper", "paper reports", "results/", "norml (final held-out eval_post_return)", "verdict"], rows
    )


def write_readme_section(readme: str | Path, lines: list[str]) -> None:
    """Replace the text between the claims markers of `readme` (atomically); refuse if absent."""
    path = Path(readme)
    text = path.read_text()
    if BEGIN not in text or END not in text:
        raise ValueError(f"{str(path)!r} has no claims markers ({BEGIN!r} ... {END!r})")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    write_text_atomic(path, head + BEGIN + "\n" + "\n".join(lines) + "\n" + END + tail)
