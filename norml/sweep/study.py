"""`run_study`: a sweep from Python (what `norml sweep` runs after parsing its arguments), and its
results: DIR/trials.csv, DIR/best_config.json and the table of trials.
"""

from __future__ import annotations

import csv
import datetime
import io
import json
import multiprocessing
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from norml.config import TrainConfig, load_config_file
from norml.fsutil import write_text_atomic
from norml.sweep.space import SWEPT, Range, SweepError, default_space, import_optuna, make_range
from norml.sweep.workers import (
    JOURNAL_NAME,
    STORAGE_RETRY_SECONDS,
    Reconnecting,
    SweepSpec,
    _counted_trials,
    _worker_entry,
    mask_url,
    open_storage,
    worker_main,
)

SAMPLERS = ("random", "tpe")


@dataclass(frozen=True)
class SweepResult:
    """What `run_study` returns: the study, where it lives, and its best trial (None without a
    complete trial)."""

    study_name: str
    out: Path  # DIR: sweep.json, trials.csv, best_config.json, trials/NNN/
    base: TrainConfig  # the config every trial starts from (the swept fields replaced)
    space: tuple[Range, ...]
    rows: tuple[dict[str, Any], ...]  # every trial (as trials.csv), complete ones best first
    best_config: TrainConfig | None  # the best trial's full config (as best_config.json)

    @property
    def best(self) -> dict[str, Any] | None:
        """The best trial's row (number, state, objective, the swept fields, seconds, run_dir)."""
        return self.rows[0] if self.rows and self.rows[0]["objective"] is not None else None

    @property
    def objective(self) -> float | None:
        """The best trial's objective: its last held-out eval_post_return."""
        return None if self.best is None else self.best["objective"]


def trial_rows(study) -> list[dict[str, Any]]:
    """All trials, complete ones by objective (best first), then the rest by number."""
    rows = []
    for t in study.get_trials(deepcopy=False):
        rows.append(
            {
                "number": t.number,
                "state": t.state.name,
                "objective": t.value if t.state.name == "COMPLETE" else None,
                **{name: t.params.get(name) for name in SWEPT},
                "seconds": t.user_attrs.get("seconds"),
                "run_dir": t.user_attrs.get("run_dir"),
                "error": t.user_attrs.get("error", "surplus" if t.user_attrs.get("surplus") else None),
            }
        )
    return sorted(rows, key=lambda r: (r["objective"] is None, -(r["objective"] or 0.0), r["number"]))


def format_table(rows: list[dict[str, Any]]) -> str:
    """The trials (`trial_rows`) as the text table a sweep prints: one line per trial."""

    def num(v, spec):
        return "-" if v is None else format(v, spec)

    lines = [
        f"{'trial':>5}  {'state':<8}  {'objective':>10}  {'outer_lr':>10}  "
        f"{'inner_lr_init':>13}  {'log_std_init':>12}  {'seconds':>7}"
    ]
    for r in rows:
        lines.append(
            f"{r['number']:>5}  {r['state']:<8}  {num(r['objective'], '.4f'):>10}  {num(r['outer_lr'], '.3e'):>10}  "
            f"{num(r['inner_lr_init'], '.3e'):>13}  {num(r['log_std_init'], '.3f'):>12}  {num(r['seconds'], '.1f'):>7}"
            + (f"  {r['error']}" if r["error"] else "")
        )
    return "\n".join(lines)


def write_results(study, out_dir: Path) -> dict[str, Any] | None:
    """DIR/trials.csv; DIR/best_config.json (the best trial's full config, for `norml train
    --config`). Returns the best row, or None without a complete trial."""
    rows = trial_rows(study)
    columns = ["number", "state", "objective", *SWEPT, "seconds", "run_dir", "error"]
    table = io.StringIO(newline="")
    writer = csv.DictWriter(table, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    write_text_atomic(out_dir / "trials.csv", table.getvalue())
    if not rows or rows[0]["objective"] is None:
        return None
    best = study.get_trials(deepcopy=False)[rows[0]["number"]]
    write_text_atomic(out_dir / "best_config.json", json.dumps(best.user_attrs["config"], indent=2) + "\n")
    return rows[0]


def check_counts(trials: int, workers: int, seed: int, prefix: str = "") -> None:
    """trials and workers >= 1, seed >= 0 (`prefix` "--" names them as flags)."""
    for name, value, least in (("trials", trials, 1), ("workers", workers, 1), ("seed", seed, 0)):
        if value < least:
            raise SweepError(f"{prefix}{name} must be >= {least}, got {value}")


def _open_study(optuna, storage: str | None, out: Path, study_name: str, base: TrainConfig, retry: float):
    """The study `study_name` (created if new) in `storage`; refuses one that sweeps another env
    or algorithm. A fresh `out` left empty by a storage that cannot open is removed."""
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"cannot create out {str(out)!r}: {exc.strerror}") from None
    try:
        opened = open_storage(storage, out, retry)
        try:
            study = optuna.create_study(
                storage=opened, study_name=study_name, direction="maximize", load_if_exists=True
            )
        except Exception as exc:
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise SweepError(f"cannot open study {study_name!r} in the storage: {first}") from None
    except SweepError:
        if created and not any(out.iterdir()):
            out.rmdir()  # nothing is left behind by a sweep that could not start
        raise
    for key in ("env", "algo"):
        stored = study.user_attrs.get(key)
        if stored is None:
            study.set_user_attr(key, getattr(base, key))
        elif stored != getattr(base, key):
            raise SweepError(
                f"study {study_name!r} sweeps {key} {stored!r}, not {getattr(base, key)!r}; choose another study name"
            )
    return opened, study


def _run_workers(spec: SweepSpec, workers: int) -> None:
    if workers == 1:
        worker_main(spec, 0)
        return
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_worker_entry, args=(spec, w), name=f"norml-sweep-{w}") for w in range(workers)]
    for p in procs:
        p.start()
    try:
        for p in procs:
            p.join()
    except KeyboardInterrupt:
        for p in procs:
            p.join(timeout=30)
        raise
    for w, p in enumerate(procs):
        if p.exitcode:
            print(f"norml: sweep worker {w} exited with code {p.exitcode}", file=sys.stderr)


def run_study(
    env: str,
    algo: str,
    *,
    trials: int,
    out: str | Path | None = None,
    storage: str | None = None,
    study_name: str | None = None,
    fields: Mapping[str, Any] | None = None,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    config_file: str | Path | None = None,
    network: str | None = None,
    workers: int = 1,
    sampler: str = "random",
    seed: int = 0,
    quiet: bool = False,
    storage_retry: float = STORAGE_RETRY_SECONDS,
) -> SweepResult:
    """Sweep `algo` on `env` until the study holds `trials` trials; the Python form of `norml sweep`.

    Each trial trains the (env, algo) preset (with `config_file`'s fields, then `fields`, over it;
    `network` as for `norml train`) with sampled outer_lr, inner_lr_init and log_std_init in
    OUT/trials/NNN/; its objective is the last iteration's held-out eval_post_return (maximized).

    - `out`: the sweep directory (default runs/sweep-ENV-ALGO-TIME); re-running resumes it.
    - `storage`: a journal file path or a database URL (default OUT/study.journal); `study_name`
      defaults to ENV-ALGO.
    - `fields`: config fields, e.g. {"iterations": 200}; a swept field given here is held fixed.
    - `ranges`: {field: (low, high)} replacing the default ranges (`default_space`), on the
      field's scale (log for the learning rates).
    - `workers` processes on this machine; `sampler` "random" (the paper's) or "tpe"; `seed` seeds
      the sampler and every trial's training. `quiet`: no progress lines on stdout.
    - `storage_retry`: seconds to wait for a database server that is down or restarting (the
      workers retry with exponential backoff) before a SweepError.

    Writes OUT/sweep.json, OUT/trials.csv and, with a complete trial, OUT/best_config.json.
    Raises SweepError (an unknown env, bad arguments, Optuna missing, a storage that cannot open
    or a database that stays unreachable).
    """
    from norml.presets import resolve_config

    check_counts(trials, workers, seed)
    if storage_retry < 0:
        raise SweepError(f"storage_retry must be >= 0 seconds, got {storage_retry}")
    if sampler not in SAMPLERS:
        raise SweepError(f"sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    overrides = {**(fields or {}), "seed": seed}
    file_fields = load_config_file(config_file) if config_file else {}
    base = resolve_config(env, algo, file_fields, overrides, network=network)
    if base.eval_every < 1:
        raise SweepError("the objective is the held-out eval_post_return: eval_every must be >= 1")
    space = {k: r for k, r in default_space(base).items() if k not in overrides}
    for name, (low, high) in (ranges or {}).items():
        space[name] = make_range(name, low, high, space)
    if not space:
        raise SweepError("nothing to sweep: every swept field is fixed")
    optuna = import_optuna()

    out = Path(out or Path("runs") / f"sweep-{base.env}-{base.algo}-{datetime.datetime.now():%Y%m%d-%H%M%S}")
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / "sweep.json").exists())):
        raise SweepError(f"out {str(out)!r} exists and is not a sweep directory")
    study_name = study_name or f"{base.env}-{base.algo}"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    opened, study = _open_study(optuna, storage, out, study_name, base, storage_retry)
    spec = SweepSpec(
        str(out), storage, study_name, sampler, seed, trials, base, tuple(space.values()), quiet, storage_retry
    )
    write_text_atomic(
        out / "sweep.json",
        json.dumps(
            {
                "study": study_name,
                "storage": mask_url(storage) if storage else JOURNAL_NAME,
                "sampler": sampler,
                "seed": seed,
                "trials": trials,
                "space": [r.to_dict() for r in space.values()],
                "base_config": base.to_dict(),
            },
            indent=2,
        )
        + "\n",
    )
    done = _counted_trials(study, optuna)
    workers = min(workers, max(trials - done, 0))
    if not quiet:
        print(
            f"sweep {study_name!r}: {base.env} {base.algo}, {trials} trials ({done} already in the study), "
            f"{workers} worker(s), {sampler} sampler; "
            + ", ".join(f"{r.name} in [{r.low:.4g}, {r.high:.4g}]{' log' if r.log else ''}" for r in space.values()),
            flush=True,
        )
    if workers:
        _run_workers(spec, workers)

    def results():
        study = optuna.load_study(study_name=study_name, storage=opened)
        return write_results(study, out), tuple(trial_rows(study))

    best, rows = Reconnecting(storage, storage_retry)(results)
    best_config = None
    if best is not None:
        best_config = TrainConfig.from_dict(json.loads((out / "best_config.json").read_text()))
    return SweepResult(study_name, out, base, spec.space, rows, best_config)
