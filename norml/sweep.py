"""`norml sweep`: random search (or TPE) over beta, alpha and the initial log-std, on Optuna.

The paper (section 5) "randomly sweep[s] the following three hyperparameters: the outer learning
rate beta, the adaptation learning rate alpha, and the initial value of the policy standard
deviation". A sweep is an Optuna study: each trial trains the (env, algo) preset with sampled
`outer_lr`, `inner_lr_init` and `log_std_init` in its own run directory `DIR/trials/NNN/`, and
its objective is the final held-out post-adaptation return (`eval_post_return` of the last
iteration), maximized.

Storage. By default the study lives in `DIR/study.journal`, Optuna's JournalStorage with a file
backend: an append-only log guarded by a lock file, which Optuna recommends for several
processes on one machine (SQLite serializes writers with a database-wide lock and fails with
"database is locked" under concurrent writes). `--storage PATH` picks another journal file;
`--storage URL` (postgresql://, mysql://, sqlite:///...) is passed to Optuna's RDBStorage, so
workers on many machines can share one study through a database server.

`--trials N` is the size of the study: workers stop once it holds N trials (all states, a
trial interrupted by Ctrl-C excepted), so re-running the same command after an interruption
finishes the sweep. Workers on this machine draw new trials under a file lock in DIR, so they
never overshoot N; workers on other machines sharing a database can overshoot by at most one
trial each (those are marked pruned, with user attribute "surplus").

Optuna is an optional dependency (`pip install 'norml[sweep]'`), imported only when a sweep runs.
"""

from __future__ import annotations

import contextlib
import csv
import datetime
import io
import json
import math
import multiprocessing
import re
import sys
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from norml.config import ConfigError, TrainConfig, load_config_file
from norml.errors import NormlError
from norml.fsutil import write_text_atomic

SWEPT = ("outer_lr", "inner_lr_init", "log_std_init")
JOURNAL_NAME = "study.journal"
INSTALL_HINT = "norml sweep needs Optuna: pip install 'norml[sweep]' (or pip install optuna)"
EXIT_NO_COMPLETE_TRIAL = 1


class SweepError(NormlError, ValueError):
    """A sweep that cannot start (printed as one `norml: error:` line, exit 2)."""


def import_optuna() -> Any:  # the optuna module (an optional dependency)
    try:
        import optuna
    except ImportError:
        raise SweepError(INSTALL_HINT) from None
    return optuna


# ----------------------------------------------------------------------------- search space


@dataclass(frozen=True)
class Range:
    name: str
    low: float
    high: float
    log: bool

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "low": self.low, "high": self.high, "log": self.log}


def default_space(config: TrainConfig) -> dict[str, Range]:
    """The paper's three hyperparameters around `config`'s values: beta and alpha log-uniform over
    value/10 .. value*10, the initial log-std uniform over value-1.5 .. value+1.5. Algorithms that
    take no inner step (dr) keep alpha = 0."""
    from norml.algorithms import ALGORITHMS

    space = {"outer_lr": Range("outer_lr", config.outer_lr / 10, config.outer_lr * 10, True)}
    if ALGORITHMS[config.algo].adapts and config.inner_lr_init > 0:
        space["inner_lr_init"] = Range("inner_lr_init", config.inner_lr_init / 10, config.inner_lr_init * 10, True)
    space["log_std_init"] = Range("log_std_init", config.log_std_init - 1.5, config.log_std_init + 1.5, False)
    return space


def parse_range(text: str, space: dict[str, Range]) -> Range:
    """'outer_lr=1e-4:1e-2' -> a Range (keeping the field's scale: log for the learning rates)."""
    name, sep, bounds = text.partition("=")
    name = name.strip().replace("-", "_")
    if not sep or bounds.count(":") != 1:
        raise SweepError(f"--range {text!r} is not of the form FIELD=LOW:HIGH")
    if name not in SWEPT:
        raise SweepError(f"--range {name!r}: only {', '.join(SWEPT)} are swept")
    if name not in space:
        raise SweepError(
            f"--range {name!r}: {name} is not swept here "
            f"(held fixed by the algorithm or a --{name.replace('_', '-')} flag)"
        )
    try:
        low, high = (float(v) for v in bounds.split(":"))
    except ValueError:
        raise SweepError(f"--range {text!r}: LOW and HIGH must be numbers") from None
    log = space[name].log
    if not (math.isfinite(low) and math.isfinite(high) and low < high) or (log and low <= 0):
        raise SweepError(f"--range {text!r}: needs finite LOW < HIGH{' and LOW > 0 (log scale)' if log else ''}")
    return Range(name, low, high, log)


def _distributions(optuna, space: dict[str, Range]) -> dict[str, Any]:
    return {r.name: optuna.distributions.FloatDistribution(r.low, r.high, log=r.log) for r in space.values()}


# ----------------------------------------------------------------------------- storage, sampler


def mask_url(url: str) -> str:
    return re.sub(r"(://[^:/@]+):[^@]*@", r"\1:***@", url)


def _open_database(optuna, url: str, attempts: int = 8):
    """RDBStorage, retried while another worker is creating the schema of a fresh database
    (the loser of that race gets a unique-key violation from the server)."""
    for attempt in range(attempts):
        try:
            return optuna.storages.RDBStorage(url)
        except ImportError:
            raise
        except Exception as exc:
            racing = "duplicate key" in str(exc) or "already exists" in str(exc)
            if not racing or attempt == attempts - 1:
                raise
            time.sleep(0.5 * (attempt + 1))


def open_storage(storage: str | None, out_dir: Path):
    """An Optuna storage: a journal file (default DIR/study.journal, or a path) or a database URL."""
    optuna = import_optuna()
    shown = mask_url(storage) if storage else str(out_dir / JOURNAL_NAME)
    try:
        if storage is not None and "://" in storage:
            return _open_database(optuna, storage)
        path = Path(storage) if storage else out_dir / JOURNAL_NAME
        path.parent.mkdir(parents=True, exist_ok=True)
        from optuna.storages.journal import JournalFileBackend

        return optuna.storages.JournalStorage(JournalFileBackend(str(path)))
    except Exception as exc:  # a driver missing, a server not reachable, a file not writable
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        if isinstance(exc, ImportError):
            # SQLAlchemy >= 2.1 maps postgresql:// to psycopg 3; postgresql+psycopg2:// picks psycopg2
            first += (
                " (install the database driver: pip install 'norml[postgres]' (psycopg 3) for"
                " postgresql://, or psycopg2-binary with postgresql+psycopg2://)"
            )
        raise SweepError(f"cannot open storage {shown!r}: {first}") from None


def make_sampler(kind: str, seed: int, worker: int):
    """`random`: every trial's parameters depend only on (seed, trial number), so a sweep samples
    the same points with any number of workers. `tpe`: Optuna's TPE with the constant liar for
    parallel workers, seeded per worker (a parallel TPE sweep is not reproducible)."""
    optuna = import_optuna()
    if kind == "tpe":
        return optuna.samplers.TPESampler(seed=seed * 1009 + worker, constant_liar=True)

    base_sampler: Any = optuna.samplers.BaseSampler  # a class from the optional optuna module

    class TrialSeededRandomSampler(base_sampler):
        def infer_relative_search_space(self, study, trial):
            return {}

        def sample_relative(self, study, trial, search_space):
            return {}

        def sample_independent(self, study, trial, param_name, param_distribution):
            sub_seed = zlib.crc32(f"{seed}/{trial.number}/{param_name}".encode())
            return optuna.samplers.RandomSampler(seed=sub_seed).sample_independent(
                study, trial, param_name, param_distribution
            )

    return TrialSeededRandomSampler()


# ----------------------------------------------------------------------------- workers


@dataclass(frozen=True)
class SweepSpec:
    """Everything a worker process needs (picklable for multiprocessing's spawn)."""

    out_dir: str
    storage: str | None
    study_name: str
    sampler: str
    seed: int
    trials: int
    base: TrainConfig
    space: tuple[Range, ...]


def _counted(trial, optuna) -> bool:
    return not (trial.state == optuna.trial.TrialState.FAIL and trial.user_attrs.get("interrupted"))


@contextlib.contextmanager
def _file_lock(path: Path):
    try:
        import fcntl
    except ImportError:  # not POSIX: no local lock (the surplus check still bounds N)
        yield
        return
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _ask(study, spec: SweepSpec, optuna, distributions):
    """A new trial, or None once the study holds `spec.trials` trials."""
    with _file_lock(Path(spec.out_dir) / ".ask.lock"):
        if sum(_counted(t, optuna) for t in study.get_trials(deepcopy=False)) >= spec.trials:
            return None
        trial = study.ask(distributions)
    if trial.number >= spec.trials + _uncounted(study, optuna):  # another machine got there first
        trial.set_user_attr("surplus", True)
        study.tell(trial, state=optuna.trial.TrialState.PRUNED)
        return None
    return trial


def _uncounted(study, optuna) -> int:
    return sum(not _counted(t, optuna) for t in study.get_trials(deepcopy=False))


def run_trial(spec: SweepSpec, params: dict[str, float], number: int) -> tuple[float | None, dict[str, Any]]:
    """Train one trial; returns (objective or None if it failed, user attributes)."""
    from norml.config import validate
    from norml.training.train import NonFiniteError, train

    run_dir = Path(spec.out_dir) / "trials" / f"{number:03d}"
    attrs: dict[str, Any] = {"run_dir": str(run_dir)}
    start = time.perf_counter()
    try:
        config = validate(spec.base.replace(**params))
        attrs["config"] = config.to_dict()
        result = train(config, run_dir, force=True)
        value = result.metrics[-1].get("eval_post_return") if result.metrics else None
        if value is None or not math.isfinite(value):
            attrs["error"] = f"non-finite or missing eval_post_return at the last iteration ({value})"
            value = None
    except NonFiniteError as exc:
        attrs["error"], value = str(exc), None
    except ConfigError as exc:
        attrs["error"], value = f"invalid config: {exc}", None
    attrs["seconds"] = round(time.perf_counter() - start, 2)
    return value, attrs


def worker_main(spec: SweepSpec, worker: int) -> int:
    """Run trials until the study holds `spec.trials`; one line per finished trial."""
    optuna = import_optuna()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(
        study_name=spec.study_name,
        storage=open_storage(spec.storage, Path(spec.out_dir)),
        sampler=make_sampler(spec.sampler, spec.seed, worker),
    )
    distributions = _distributions(optuna, {r.name: r for r in spec.space})
    while True:
        trial = _ask(study, spec, optuna, distributions)
        if trial is None:
            return 0
        try:
            value, attrs = run_trial(spec, dict(trial.params), trial.number)
        except KeyboardInterrupt:
            trial.set_user_attr("interrupted", True)
            study.tell(trial, state=optuna.trial.TrialState.FAIL)
            raise
        except Exception as exc:  # a bug in one trial must not end the sweep
            value, attrs = None, {"error": f"{type(exc).__name__}: {exc}"}
        for key, v in attrs.items():
            trial.set_user_attr(key, v)
        shown = ", ".join(f"{k}={v:.4g}" for k, v in trial.params.items())
        if value is None:
            study.tell(trial, state=optuna.trial.TrialState.FAIL)
            print(f"trial {trial.number}: failed ({attrs.get('error')}) [{shown}]", flush=True)
        else:
            study.tell(trial, value)
            print(f"trial {trial.number}: objective {value:.4f} [{shown}] in {attrs['seconds']:.1f} s", flush=True)


def _worker_entry(spec: SweepSpec, worker: int) -> None:  # a spawned process
    try:
        code = worker_main(spec, worker)
    except KeyboardInterrupt:
        code = 130
    except Exception as exc:
        print(f"norml: sweep worker {worker}: error: {exc}", file=sys.stderr, flush=True)
        code = 1
    sys.exit(code)


# ----------------------------------------------------------------------------- results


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


# --------------------------------------------------------- command line (its arguments: norml/cli/sweep.py)


def run_sweep(args) -> int:
    from norml.presets import resolve_config

    if args.trials < 1:
        raise SweepError(f"--trials must be >= 1, got {args.trials}")
    if args.workers < 1:
        raise SweepError(f"--workers must be >= 1, got {args.workers}")
    if args.seed < 0:
        raise SweepError(f"--seed must be >= 0, got {args.seed}")
    overrides = {k[len("field_") :]: v for k, v in vars(args).items() if k.startswith("field_") and v is not None}
    overrides["seed"] = args.seed
    file_fields = load_config_file(args.config) if args.config else {}
    base = resolve_config(args.env, args.algo, file_fields, overrides, network=args.network)
    if base.eval_every < 1:
        raise SweepError("the objective is the held-out eval_post_return: eval_every must be >= 1")
    space = {k: r for k, r in default_space(base).items() if k not in overrides}
    for text in args.range:
        r = parse_range(text, space)
        space[r.name] = r
    if not space:
        raise SweepError("nothing to sweep: every swept field is fixed by a flag")
    optuna = import_optuna()

    out = Path(args.out or Path("runs") / f"sweep-{base.env}-{base.algo}-{datetime.datetime.now():%Y%m%d-%H%M%S}")
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / "sweep.json").exists())):
        raise SweepError(f"--out {str(out)!r} exists and is not a sweep directory")
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"cannot create --out {str(out)!r}: {exc.strerror}") from None
    study_name = args.study or f"{base.env}-{base.algo}"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        storage = open_storage(args.storage, out)
        try:
            study = optuna.create_study(
                storage=storage, study_name=study_name, direction="maximize", load_if_exists=True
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
                f"study {study_name!r} sweeps {key} {stored!r}, not {getattr(base, key)!r}; choose another --study"
            )

    spec = SweepSpec(
        str(out), args.storage, study_name, args.sampler, args.seed, args.trials, base, tuple(space.values())
    )
    write_text_atomic(
        out / "sweep.json",
        json.dumps(
            {
                "study": study_name,
                "storage": mask_url(args.storage) if args.storage else JOURNAL_NAME,
                "sampler": args.sampler,
                "seed": args.seed,
                "trials": args.trials,
                "space": [r.to_dict() for r in space.values()],
                "base_config": base.to_dict(),
            },
            indent=2,
        )
        + "\n",
    )
    done = sum(_counted(t, optuna) for t in study.get_trials(deepcopy=False))
    workers = min(args.workers, max(args.trials - done, 0))
    print(
        f"sweep {study_name!r}: {base.env} {base.algo}, {args.trials} trials ({done} already in the study), "
        f"{workers} worker(s), {args.sampler} sampler; "
        + ", ".join(f"{r.name} in [{r.low:.4g}, {r.high:.4g}]{' log' if r.log else ''}" for r in space.values()),
        flush=True,
    )
    if workers == 1:
        worker_main(spec, 0)
    elif workers > 1:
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
    study = optuna.load_study(study_name=study_name, storage=storage)
    best = write_results(study, out)
    print(format_table(trial_rows(study)))
    if best is None:
        print(f"norml: error: no trial of study {study_name!r} completed; see {out}/trials.csv", file=sys.stderr)
        return EXIT_NO_COMPLETE_TRIAL
    print(
        f"best: trial {best['number']}, objective {best['objective']:.4f}\n"
        f"  wrote {out}/trials.csv and {out}/best_config.json "
        f"(train it: norml train --env {base.env} --algo {base.algo} --config {out}/best_config.json)"
    )
    return 0
