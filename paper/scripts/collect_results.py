"""Copy the small artifacts of experiment folders into results/, for committing.

usage: python paper/scripts/collect_results.py SRC [SRC ...] --into results/ [--commit SHA]
       [--checkpoints auto|all|latest]

SRC is an experiment folder (`norml experiment NAME --out SRC`); it lands in results/<basename>,
runs behind symlinked folders as real copies.
Per run directory: config.json, metrics.jsonl and the latest checkpoint (`--checkpoints auto`,
the default, copies every checkpoint of a run that kept them all, keep_checkpoints = 0: the
advantage figures draw A_psi at each; `all` / `latest` force either). Per experiment:
figures/*.json (and *.json.gz), report.md and summary.json, plus
PROVENANCE.json (the experiment folder's name, the code commit that trained it, the copy time,
the runs relative to the folder, the sizes; no absolute path of the machine that trained them,
as the figures' report.md and data name runs relative to the experiment folder too). TensorBoard
files and older checkpoints stay behind: `norml paper-figures results/NAME` and `norml claims
results/` redraw everything from what is copied, and `norml train --resume` continues a run.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

from norml import run_dir
from norml.errors import NormlError
from norml.figures import Run, find_runs
from norml.fsutil import write_text_atomic

RUN_FILES = (run_dir.CONFIG, run_dir.METRICS)
FIGURE_SUFFIXES = (".json", ".json.gz", ".md")  # .json.gz: the large per-step data (the pitch)


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def copy_run(run: Run, dest: Path, checkpoints_mode: str) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    for name in RUN_FILES:  # both exist: find_runs has read them
        shutil.copy2(run.path / name, dest / name)
    if not run_dir.has_checkpoint(run.path):
        return  # a run without a checkpoint yet: its metrics still count
    keep_all = checkpoints_mode == "all" or (checkpoints_mode == "auto" and run.config.keep_checkpoints == 0)
    steps = [run_dir.checkpoint_dir(run.path, i) for i in run_dir.available(run.path)]
    chosen = steps if keep_all else [run_dir.checkpoint_dir(run.path)]
    out = run_dir.checkpoints_dir(dest)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir()
    for step in chosen:
        shutil.copytree(step, out / step.name)
    shutil.copy2(run_dir.checkpoints_dir(run.path) / run_dir.LATEST, out / run_dir.LATEST)


def collect(src: Path, into: Path, commit: str | None, checkpoints_mode: str = "auto") -> dict:
    dest = into / src.name
    # the runs `norml figures` reads, one or two levels down, through symlinked folders too:
    # fig7's `norml` is a link to fig6b's run, and results/ gets a real copy of it
    runs = find_runs([src])
    for run in runs:
        copy_run(run, dest / run.path.relative_to(src), checkpoints_mode)
    figures = src / "figures"
    if figures.is_dir():
        (dest / "figures").mkdir(parents=True, exist_ok=True)
        for f in figures.iterdir():
            if f.name.endswith(FIGURE_SUFFIXES):
                shutil.copy2(f, dest / "figures" / f.name)
    provenance = {
        "source": src.name,  # the experiment folder's name: no path of the training machine
        "code_commit": commit,
        "copied": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "runs": [str(r.path.relative_to(src)) for r in runs],
        "bytes": _size(dest),
    }
    write_text_atomic(dest / "PROVENANCE.json", json.dumps(provenance, indent=2) + "\n")
    return provenance


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sources", nargs="+", type=Path)
    parser.add_argument("--into", type=Path, required=True)
    parser.add_argument("--commit", help="the commit of the code that trained these runs")
    parser.add_argument("--checkpoints", choices=("auto", "all", "latest"), default="auto")
    args = parser.parse_args(argv)
    for src in args.sources:
        if not src.is_dir():
            parser.error(f"{str(src)!r} is not a directory")
        try:
            p = collect(src, args.into, args.commit, args.checkpoints)
        except NormlError as exc:  # a run that cannot be read: one line, before anything of it is copied
            print(f"collect_results: error: {exc}", file=sys.stderr)
            return 2
        print(f"{src} -> {args.into / src.name}: {len(p['runs'])} run(s), {p['bytes'] / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
