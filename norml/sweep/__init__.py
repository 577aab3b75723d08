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

A database server that restarts or goes away mid-study pauses the workers: every storage call
that fails for a lost connection is retried with exponential backoff (0.5 s doubling, at most
10 s apart) for up to `storage_retry` seconds (default 120, `--storage-retry`), SQLAlchemy's
pool_pre_ping replaces the connections the restart closed, and a trial that was training
meanwhile is told its result once the server is back, so the study still ends with N trials.
A server down for longer ends the sweep with a SweepError naming the storage (password masked).
(An outage within the few round trips of `study.ask`, after Optuna created a trial and before
it stored the trial's values, can leave that trial RUNNING, counted as one a killed worker left.)

From Python: `run_study(env, algo, trials=N, out=DIR, ...)` runs the same sweep and returns a
`SweepResult` (the best trial's config and objective, every trial's row); `norml sweep` parses
its arguments (norml/cli/sweep.py) and calls it.

Layout: norml/sweep/space.py (the swept fields, their ranges, the samplers), workers.py (the
storage, drawing and training trials), study.py (`run_study`, trials.csv, best_config.json).
Optuna is an optional dependency (`pip install 'norml[sweep]'`), imported only when a sweep runs.
"""

from norml.sweep.space import (
    INSTALL_HINT,
    SWEPT,
    Range,
    SweepError,
    default_space,
    import_optuna,
    make_range,
    make_sampler,
    parse_range,
)
from norml.sweep.study import (
    SAMPLERS,
    SweepResult,
    check_counts,
    format_table,
    run_study,
    trial_rows,
    write_results,
)
from norml.sweep.workers import (
    JOURNAL_NAME,
    STORAGE_RETRY_SECONDS,
    SweepSpec,
    mask_url,
    open_storage,
    run_trial,
    worker_main,
)

EXIT_NO_COMPLETE_TRIAL = 1  # `norml sweep`'s exit status when no trial completed

__all__ = [
    "EXIT_NO_COMPLETE_TRIAL",
    "INSTALL_HINT",
    "JOURNAL_NAME",
    "SAMPLERS",
    "STORAGE_RETRY_SECONDS",
    "SWEPT",
    "Range",
    "SweepError",
    "SweepResult",
    "SweepSpec",
    "check_counts",
    "default_space",
    "format_table",
    "import_optuna",
    "make_range",
    "make_sampler",
    "mask_url",
    "open_storage",
    "parse_range",
    "run_study",
    "run_trial",
    "trial_rows",
    "worker_main",
    "write_results",
]
