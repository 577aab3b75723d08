"""The workers of a sweep: the study's storage, drawing trials up to the study's size, and
training one trial (its objective: the last iteration's held-out eval_post_return).

The storage is a journal file (Optuna's JournalStorage with a file backend, for processes on one
machine) or a database URL (RDBStorage, for workers on many machines); see norml/sweep/__init__.py.
"""

from __future__ import annotations

import contextlib
import math
import re
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from norml.config import TrainConfig
from norml.errors import ConfigError
from norml.sweep.space import Range, SweepError, _distributions, import_optuna, make_sampler

JOURNAL_NAME = "study.journal"
STORAGE_RETRY_SECONDS = 120.0  # how long a sweep waits for a database server that went away


def mask_url(url: str) -> str:
    """`url` with its password replaced by `***` (`postgresql://user:***@host/db`)."""
    return re.sub(r"(://[^:/@]+):[^@]*@", r"\1:***@", url)


def _connection_lost(exc: BaseException) -> BaseException | None:
    """The error in `exc`'s chain (Optuna's StorageInternalError wraps SQLAlchemy's, which wraps
    the driver's) saying the connection to the database failed, rather than the query; or None."""
    from sqlalchemy import exc as sa

    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, (sa.OperationalError, sa.InterfaceError, sa.DisconnectionError)):
            return seen
        # the driver's own, unwrapped (psycopg.OperationalError: refused, shutting down, terminated)
        if any(c.__name__ == "OperationalError" for c in type(seen).__mro__):
            return seen
        seen = seen.__cause__ or seen.__context__
    return None


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


class Reconnecting:
    """Runs storage calls, retrying those that fail for a lost database connection with
    exponential backoff (0.5 s doubling, at most 10 s apart) for up to `seconds` in all; then a
    SweepError naming the storage. A server restart mid-study thus only pauses the workers."""

    def __init__(self, url: str | None, seconds: float = STORAGE_RETRY_SECONDS):
        self.shown = mask_url(url or "")
        # a database server can go away; a journal file or an SQLite file cannot
        self.enabled = url is not None and "://" in url and not url.startswith("sqlite")
        self.seconds = seconds

    def __call__(self, call, *args, **kwargs):
        start, delay, warned = time.monotonic(), 0.5, False
        while True:
            try:
                return call(*args, **kwargs)
            except Exception as exc:
                waited = time.monotonic() - start
                lost = _connection_lost(exc) if self.enabled else None
                if lost is None:
                    raise
                if waited >= self.seconds:
                    raise SweepError(
                        f"the database {self.shown!r} has been unreachable for {waited:.0f} s; giving up: "
                        f"{_first_line(lost)}"
                    ) from None
                if not warned:  # once per outage: the sweep is waiting, not hung
                    print(
                        f"norml: sweep: lost the database {self.shown!r}; retrying for up to "
                        f"{self.seconds:.0f} s: {_first_line(lost)}",
                        file=sys.stderr,
                        flush=True,
                    )
                    warned = True
                time.sleep(min(delay, max(self.seconds - waited, 0.0)))
                delay = min(2 * delay, 10.0)


def _create_database(optuna, url: str, engine_kwargs: dict[str, Any], attempts: int):
    """RDBStorage, retried while another worker is creating the schema of a fresh database
    (the loser of that race gets a unique-key violation from the server)."""
    for attempt in range(attempts):
        try:
            return optuna.storages.RDBStorage(url, engine_kwargs=engine_kwargs)
        except ImportError:
            raise
        except Exception as exc:
            racing = "duplicate key" in str(exc) or "already exists" in str(exc)
            if not racing or attempt == attempts - 1:
                raise
            time.sleep(0.5 * (attempt + 1))


def _open_database(optuna, url: str, attempts: int = 8, retry_seconds: float = STORAGE_RETRY_SECONDS):
    """RDBStorage, waiting up to `retry_seconds` for a server that is down."""
    # pool_pre_ping: a pooled connection that a server restart closed is replaced, not used
    engine_kwargs: dict[str, Any] = {"pool_pre_ping": True}
    if url.startswith(("postgresql", "mysql")):
        engine_kwargs["connect_args"] = {"connect_timeout": 10}  # an unreachable host fails fast
    return Reconnecting(url, retry_seconds)(_create_database, optuna, url, engine_kwargs, attempts)


def open_storage(storage: str | None, out_dir: Path, retry_seconds: float = STORAGE_RETRY_SECONDS):
    """An Optuna storage: a journal file (default DIR/study.journal, or a path) or a database URL
    (waiting up to `retry_seconds` for a server that is down)."""
    optuna = import_optuna()
    shown = mask_url(storage) if storage else str(out_dir / JOURNAL_NAME)
    try:
        if storage is not None and "://" in storage:
            return _open_database(optuna, storage, retry_seconds=retry_seconds)
        path = Path(storage) if storage else out_dir / JOURNAL_NAME
        path.parent.mkdir(parents=True, exist_ok=True)
        from optuna.storages.journal import JournalFileBackend

        return optuna.storages.JournalStorage(JournalFileBackend(str(path)))
    except SweepError:
        raise
    except Exception as exc:  # a driver missing, a server not reachable, a file not writable
        first = _first_line(exc)
        if isinstance(exc, ImportError):
            # SQLAlchemy >= 2.1 maps postgresql:// to psycopg 3; postgresql+psycopg2:// picks psycopg2
            first += (
                " (install the database driver: pip install 'norml[postgres]' (psycopg 3) for"
                " postgresql://, or psycopg2-binary with postgresql+psycopg2://)"
            )
        raise SweepError(f"cannot open storage {shown!r}: {first}") from None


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
    quiet: bool = False  # no line per finished trial
    storage_retry: float = STORAGE_RETRY_SECONDS  # seconds to wait for a database that went away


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


def _ask(study, spec: SweepSpec, optuna, distributions, db: Reconnecting):
    """A new trial with its parameters, or None once the study holds `spec.trials` trials.

    Each storage call is retried on its own (`db`), never the whole ask: an outage between the
    call creating the trial and those writing its parameters then finishes that trial rather than
    leaving it RUNNING without parameters and asking for another. The creation itself is made
    idempotent by a token (`_create_trial`).
    """
    with _file_lock(Path(spec.out_dir) / ".ask.lock"):
        if db(_counted_trials, study, optuna) >= spec.trials:
            return None
        trial = db(_create_trial, study, optuna, uuid.uuid4().hex)  # RUNNING, no parameters yet
    if trial.number >= spec.trials + db(_uncounted, study, optuna):  # another machine got there first
        db(trial.set_user_attr, "surplus", True)
        db(study.tell, trial, state=optuna.trial.TrialState.PRUNED, skip_if_finished=True)
        return None
    for name, distribution in distributions.items():
        # a retried suggestion whose first write did reach the server overwrites that value
        db(trial.suggest_float, name, distribution.low, distribution.high, log=distribution.log)
    return trial


ASK_TOKEN = "norml_ask_token"  # a system attribute: which ask created the trial


def _create_trial(study, optuna, token: str):
    """The RUNNING trial of this ask (`token`), created unless an earlier attempt's already was.

    Study.ask's own creation cannot be retried: when an outage cuts the call after the server
    committed the trial, a retry makes a second trial and leaves the first RUNNING for good. So
    the trial is created from a template that carries `token`, and a retry first looks for it.
    The sampler sees the same trials as under Study.ask: Study.tell, which ended the worker's
    previous trial, cleared the trial list it caches.
    """
    running = optuna.trial.TrialState.RUNNING

    def made() -> list:
        trials = study.get_trials(deepcopy=False, states=(running,))
        return [t for t in trials if t.system_attrs.get(ASK_TOKEN) == token]

    if not made():
        study.add_trial(optuna.trial.create_trial(state=running, system_attrs={ASK_TOKEN: token}))
    (frozen,) = made()
    return optuna.trial.Trial(study, frozen._trial_id)  # Optuna exposes a trial's storage id no other way


def _counted_trials(study, optuna) -> int:
    """The trials toward `--trials`: all but those a Ctrl-C interrupted."""
    return sum(_counted(t, optuna) for t in study.get_trials(deepcopy=False))


def _uncounted(study, optuna) -> int:
    return sum(not _counted(t, optuna) for t in study.get_trials(deepcopy=False))


def run_trial(spec: SweepSpec, params: dict[str, float], number: int) -> tuple[float | None, dict[str, Any]]:
    """Train one trial; returns (objective or None if it failed, user attributes)."""
    from norml.config import validate
    from norml.errors import NonFiniteError
    from norml.training.train import train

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
    """Run trials until the study holds `spec.trials`; one line per finished trial. Every storage
    call goes through `db`, so a database restart pauses the worker instead of ending it (a trial
    training meanwhile is told its result once the server is back)."""
    optuna = import_optuna()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    db = Reconnecting(spec.storage, spec.storage_retry)
    study = db(
        optuna.load_study,
        study_name=spec.study_name,
        storage=open_storage(spec.storage, Path(spec.out_dir), spec.storage_retry),
        sampler=make_sampler(spec.sampler, spec.seed, worker),
    )
    distributions = _distributions(optuna, {r.name: r for r in spec.space})
    while True:
        trial = _ask(study, spec, optuna, distributions, db)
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
            db(trial.set_user_attr, key, v)
        shown = ", ".join(f"{k}={v:.4g}" for k, v in trial.params.items())
        # skip_if_finished: a retried tell whose first try did reach the server
        if value is None:
            db(study.tell, trial, state=optuna.trial.TrialState.FAIL, skip_if_finished=True)
            line = f"trial {trial.number}: failed ({attrs.get('error')}) [{shown}]"
        else:
            db(study.tell, trial, value, skip_if_finished=True)
            line = f"trial {trial.number}: objective {value:.4f} [{shown}] in {attrs['seconds']:.1f} s"
        if not spec.quiet:
            print(line, flush=True)


def _worker_entry(spec: SweepSpec, worker: int) -> None:  # a spawned process
    from norml.compilation_cache import enable_compilation_cache

    enable_compilation_cache()  # as the norml command does: workers load what another compiled
    try:
        code = worker_main(spec, worker)
    except KeyboardInterrupt:
        code = 130
    except Exception as exc:
        print(f"norml: sweep worker {worker}: error: {exc}", file=sys.stderr, flush=True)
        code = 1
    sys.exit(code)
