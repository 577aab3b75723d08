"""report.md and summary.json: the numbers behind each figure as markdown tables.

Each `*_lines(data, name)` gives a figure's section for one env (its heading, the image and the
tables of its data); the rest is the opening table of runs, the final returns over seeds, the
lines of skipped figures and the files themselves.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np

from norml.algorithms import ALGORITHMS
from norml.figures.data import (
    PITCH_ALGOS,
    ROLLOUT_COUNT_ALGOS,
    TRAJECTORIES,
    TRAJECTORY_ALGOS,
    angle_index,
    clean,
)
from norml.figures.plots import PANEL_TITLES
from norml.figures.runs import FiguresError, Run, has_checkpoint, paper_name
from norml.figures.summary import SolveThresholds, final_held_out, fmt, markdown_table, report_lines, summarize
from norml.fsutil import writable_dir_problem, write_bytes_atomic, write_text_atomic

# ---------------------------------------------------------------------------------- files
PITCH_COMPRESSED = True  # the pitch figure's data holds every step (about 5 MB for Fig. 6b): gzip it


def data_file(name: str, compressed: bool = False) -> str:
    """The file name of figure NAME's data: NAME.json, or NAME.json.gz when `compressed`."""
    return f"{name}.json.gz" if compressed else f"{name}.json"


def write_json(out: Path, name: str, data: dict, compressed: bool = False) -> str:
    """Write `data` as out/NAME.json (or gzip-compressed out/NAME.json.gz), atomically; the
    other form of the same figure's data, left by an earlier drawing, is removed. Returns the
    file name. The gzip header holds no time or name, so the same data gives the same bytes."""
    text = json.dumps(clean(data), indent=1) + "\n"
    path = out / data_file(name, compressed)
    if compressed:
        write_bytes_atomic(path, gzip.compress(text.encode("utf-8"), mtime=0))
    else:
        write_text_atomic(path, text)
    (out / data_file(name, not compressed)).unlink(missing_ok=True)
    return path.name


def read_figure_data(folder: str | Path, name: str) -> dict | None:
    """The data of figure NAME in `folder` (a figures folder): NAME.json or NAME.json.gz, as
    `write_json` writes it; None when neither exists. FiguresError naming the file when it
    cannot be read or parsed, or when both exist (which one holds the figure is unclear)."""
    folder = Path(folder)
    plain, packed = folder / data_file(name), folder / data_file(name, True)
    if plain.is_file() and packed.is_file():
        raise FiguresError(f"{str(folder)!r} holds both {plain.name} and {packed.name}; remove the stale one")
    path = packed if packed.is_file() else plain
    if not path.is_file():
        return None
    try:
        raw = path.read_bytes()
        value = json.loads(gzip.decompress(raw) if path is packed else raw)
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError) as exc:  # BadGzipFile is an OSError
        raise FiguresError(f"figure data {str(path)!r} cannot be read ({exc})") from None
    if not isinstance(value, dict):
        raise FiguresError(f"figure data {str(path)!r} is not a JSON object")
    return value


def prepare_out(out: str | Path) -> Path:
    """The output directory `out` as a Path; FiguresError when it cannot be a writable directory."""
    out = Path(out)
    problem = writable_dir_problem(out, "--out")
    if problem:
        raise FiguresError(problem)
    return out


# ---------------------------------------------------------------------------------- the whole report
def opening_lines(runs: list[Run], seed: int) -> list[str]:
    """report.md's title and its table of the runs read."""
    lines = ["# norml figures", "", f"{len(runs)} run(s); evaluation seed {seed}.", ""]
    lines += markdown_table(
        ["run", "env", "algo", "seed", "iterations", "last eval_post_return", "checkpoints"],
        [
            [
                f"`{r.name}`",
                r.env,
                r.algo,
                str(r.seed),
                str(r.metrics[-1]["iteration"] if r.metrics else 0),
                fmt((final_held_out(r.metrics) or (None, None))[1]),
                "yes" if has_checkpoint(r) else "no",
            ]
            for r in runs
        ],
    )
    return [*lines, ""]


def summary_lines(
    out: Path, by_env: dict[str, dict[str, list[Run]]], solve_thresholds: SolveThresholds | None = None
) -> list[str]:
    """Write summary.json (the final returns over seeds; solve fractions with `solve_thresholds`,
    env -> (threshold, why)) and give its report.md section."""
    summary = summarize(by_env, solve_thresholds)
    write_json(out, "summary", summary)
    return report_lines(summary, {algo: paper_name(algo) for algo in ALGORITHMS})


def skipped_lines(skipped: list[str]) -> list[str]:
    """report.md's Skipped section, one item per line of `skipped`; no lines when it is empty."""
    return ["## Skipped", ""] + [f"- {line}" for line in skipped] + [""] if skipped else []


# ---------------------------------------------------------------------------------- one figure's section
# what each figure's data file holds, after its image
_ADVANTAGE_ABOUT = "A_psi at s = (0, 0), a = (cos w, sin w), s' = clip(s + a), for w = 0..359 degrees"
_TRAJECTORIES_ABOUT = (
    f"{TRAJECTORIES} rollouts each on phi = 0; fine-tuned from K = rollouts_per_task rollouts of the "
    "meta-policy; the lowest seed of each algorithm"
)
_PITCH_ABOUT = (
    'info["pitch"] at every step of the adapted policies\' rollouts on the held-out tasks; '
    "the lowest seed of each algorithm"
)
_ROLLOUT_COUNTS_ABOUT = (
    "latest checkpoints, the run's held-out tasks, adapted from K rollouts of the meta-policy, "
    "scored over rollouts_per_task episodes"
)


def _run_label(d: dict) -> str:
    return f"{paper_name(d['algo'])} seed {d['seed']} (iter {d['iteration']})"


def _heading(data: dict, name: str, about: str = "", compressed: bool = False) -> list[str]:
    """The env's heading and the image, with what its data file holds."""
    what = f"data: `{data_file(name, compressed)}`" + (f"; {about}" if about else "")
    return [f"### {data['env']}", "", f"![{name}]({name}.png) ({what})", ""]


def _missing_lines(algos: tuple[str, ...], present, consequence: str) -> list[str]:
    """A line naming the algorithms among `algos` not in `present` (no line if none is missing)."""
    missing = ", ".join(a for a in algos if a not in present)
    return [f"- no {missing} run with checkpoints: {consequence}", ""] if missing else []


def _band_cells(low: list | None, high: list | None, j: int) -> list[str]:
    return ["n/a (one seed)"] * 2 if low is None or high is None else [fmt(low[j]), fmt(high[j])]


def learning_curve_lines(data: dict, name: str) -> list[str]:
    """The section of learning-curve figure `name` from its `data`: per algorithm, the mean
    return and its 95 % band per iteration."""
    lines = _heading(data, name)
    for algo, d in data["algorithms"].items():
        where = (
            "held-out eval_post_return"
            if d["held_out"]
            else "**training post_return (some seed has no evaluation rows)**"
        )
        lines += [f"{d['label']} ({algo}), seeds {d['seeds']}, {where}:", ""]
        lines += markdown_table(
            ["iteration", "mean", "95 % band low", "95 % band high"],
            [
                [str(i), fmt(m)] + _band_cells(d["band_low"], d["band_high"], j)
                for j, (i, m) in enumerate(zip(d["iterations"], d["mean"], strict=True))
            ],
        )
        lines.append("")
    return lines


def advantage_lines(data: dict, name: str) -> list[str]:
    """The section of advantage figure `name` from its `data`: per run, A_psi at four angles
    and its extremes per checkpoint."""
    lines = _heading(data, name, _ADVANTAGE_ABOUT)
    header = ["iteration"] + [f"A at {a} deg" for a in (0, 90, 180, 270)]
    header += ["argmax (deg)", "A(0 deg) - A(180 deg)", "min", "max"]
    for d in data["runs"]:
        if len(d["available_checkpoints"]) < 2:
            lines.append(
                f"- {paper_name(d['algo'])} seed {d['seed']}: only checkpoint(s) {d['available_checkpoints']}; "
                "train with keep_checkpoints=0 to keep every checkpoint"
            )
        lines += [f"{paper_name(d['algo'])} seed {d['seed']}:", ""]
        lines += markdown_table(
            header,
            [
                [str(c["iteration"])]
                + [fmt(c["advantage"][angle_index(a)]) for a in (0, 90, 180, 270)]
                + [fmt(c["argmax_deg"], 0), fmt(c["a0_minus_a180"]), fmt(c["min"]), fmt(c["max"])]
                for c in d["checkpoints"]
            ],
        )
        lines.append("")
    return lines


def trajectory_lines(data: dict, name: str) -> list[str]:
    """The section of trajectory figure `name` from its `data`: per run and policy, the mean
    return, the mean final distance to the goal and the spread of final positions."""
    lines = _heading(data, name, _TRAJECTORIES_ABOUT)
    lines += _missing_lines(TRAJECTORY_ALGOS, {d["algo"] for d in data["runs"]}, "that row is missing")
    rows = [
        [
            _run_label(d),
            PANEL_TITLES[panel],
            fmt(float(np.mean(p["returns"]))),
            fmt(float(np.mean(p["final_distance"]))),
            fmt(p["final_spread"]),
        ]
        for d in data["runs"]
        for panel, p in d["panels"].items()
    ]
    lines += markdown_table(
        ["run", "policy", "mean return", "mean final distance to goal", "spread of final positions"], rows
    )
    return [*lines, ""]


def pitch_lines(data: dict, name: str) -> list[str]:
    """The section of pitch figure `name` from its `data`: per run, the pitch's step count,
    mean, std and percentiles, and the mean return."""
    lines = _heading(data, name, _PITCH_ABOUT, compressed=PITCH_COMPRESSED)
    lines += _missing_lines(PITCH_ALGOS, data["algorithms"], "one distribution only")
    lines += markdown_table(
        ["run", "steps", "mean (rad)", "std (rad)", "5 %", "50 %", "95 %", "mean return"],
        [
            [
                _run_label(d),
                str(len(d["pitch"])),
                fmt(d["mean"]),
                fmt(d["std"]),
                fmt(d["percentiles"]["5"]),
                fmt(d["percentiles"]["50"]),
                fmt(d["percentiles"]["95"]),
                fmt(d["mean_return"]),
            ]
            for d in data["algorithms"].values()
        ],
    )
    return [*lines, ""]


def rollout_count_lines(data: dict, name: str) -> list[str]:
    """The section of rollout-count figure `name` from its `data`: per algorithm and K, the
    pre- and post-update means and the post-update 95 % band."""
    lines = _heading(data, name, _ROLLOUT_COUNTS_ABOUT)
    lines += _missing_lines(ROLLOUT_COUNT_ALGOS, data["algorithms"], "one curve only")
    for algo, d in data["algorithms"].items():
        lines += [f"{d['label']} ({algo}), seeds {d['seeds']}, band: {d['band']}:", ""]
        lines += markdown_table(
            ["K", "pre-update mean", "post-update mean", "95 % band low", "95 % band high"],
            [
                [str(k), fmt(p), fmt(m)] + _band_cells(d["post_band_low"], d["post_band_high"], j)
                for j, (k, p, m) in enumerate(zip(data["rollout_counts"], d["pre_mean"], d["post_mean"], strict=True))
            ],
        )
        lines.append("")
    return lines
