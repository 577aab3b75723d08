"""Drawing: each figure's data dict onto a matplotlib figure (Agg), saved as NAME.png and NAME.pdf.

Every `draw_*` takes (data, out, name) and returns the names of the files it wrote.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from norml.figures.data import PANELS, TRAJECTORIES
from norml.figures.runs import paper_name
from norml.fsutil import write_bytes_atomic

COLORS = {
    "norml": "tab:red",
    "maml-laf": "tab:orange",
    "maml-offset": "tab:purple",
    "maml": "tab:blue",
    "dr": "tab:green",
}
PANEL_TITLES = {"meta": "Meta", "meta_offset": "Meta + Offset", "fine_tuned": "Fine-tuned"}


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
    """Draw the learning curves of `learning_curve_data` as `out/name.png` and `.pdf`; returns the file names."""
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


def draw_advantage(data: dict, out: Path, name: str) -> list[str]:
    """Draw the learned advantages of `advantage_data` as `out/name.png` and `.pdf`; returns the file names."""
    plt = _pyplot()
    runs_data, env = data["runs"], data["env"]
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


def draw_trajectories(data: dict, out: Path, name: str) -> list[str]:
    """Draw the trajectories of `trajectory_data` as `out/name.png` and `.pdf`; returns the file names."""
    plt = _pyplot()
    runs_data, env = data["runs"], data["env"]
    from norml.envs.point import BOUND, GOAL

    fig, axes = plt.subplots(len(runs_data), 3, figsize=(10, 3.4 * len(runs_data)), squeeze=False)
    for row, d in zip(axes, runs_data, strict=True):
        for ax, panel in zip(row, PANELS, strict=True):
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
    """Draw the pitch histograms of `pitch_data` as `out/name.png` and `.pdf`; returns the file names."""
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
    """Draw the returns against K of `rollout_count_data` as `out/name.png` and `.pdf`; returns the file names."""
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
