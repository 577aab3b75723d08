"""`norml sweep --storage postgresql://...`: workers of two separate sweep commands (two "machines")
share one study on a real PostgreSQL server, starting together on a fresh database.

The server is NORML_TEST_DATABASE_URL when set (a database the test may create tables in), or a
throwaway cluster started with PostgreSQL's own initdb / pg_ctl when they are installed (as the
`postgres` user when the tests run as root). Without either, or without the psycopg driver
(pip install 'norml[postgres]'), the test is skipped with the reason.
"""

import glob
import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import pytest

try:
    import optuna
except ImportError:
    optuna = None
try:
    import psycopg
except ImportError:
    psycopg = None

TINY = ["--iterations", "3", "--num-tasks", "2", "--rollouts-per-task", "2", "--eval-tasks", "2", "--eval-every", "3"]


def _pg_bin(name):
    found = shutil.which(name)
    if found:
        return found
    candidates = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return candidates[-1] if candidates else None


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def database_url():
    if optuna is None or psycopg is None:
        pytest.skip("needs optuna and psycopg (pip install 'norml[postgres]')")
    given = os.environ.get("NORML_TEST_DATABASE_URL")
    if given:
        yield given
        return
    initdb, pg_ctl = _pg_bin("initdb"), _pg_bin("pg_ctl")
    if not (initdb and pg_ctl):
        pytest.skip("no PostgreSQL server: set NORML_TEST_DATABASE_URL or install postgresql")
    prefix = []
    if os.geteuid() == 0:  # initdb refuses to run as root
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no 'postgres' user to run the server")
        prefix = ["runuser", "-u", "postgres", "--"]
    # under /tmp itself: pytest's tmp_path is private to the test user, the server's user must reach it
    root = Path(tempfile.mkdtemp(prefix="norml-pg-"))
    if prefix:
        shutil.chown(root, "postgres")
    data, port = root / "data", _free_port()

    def run(*cmd):
        done = subprocess.run([*prefix, *cmd], capture_output=True, text=True)
        assert done.returncode == 0, f"{cmd[0]} failed: {done.stderr or done.stdout}"

    run(initdb, "-D", str(data), "-A", "trust", "-U", "norml")
    run(
        pg_ctl,
        "-D",
        str(data),
        "-w",
        "-l",
        str(root / "server.log"),
        "-o",
        f"-p {port} -k {root} -c listen_addresses=127.0.0.1",
        "start",
    )
    try:
        yield f"postgresql://norml@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*prefix, pg_ctl, "-D", str(data), "-m", "immediate", "stop"], capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture
def fresh_database(database_url):
    """A new, empty database on the server: the workers race to create Optuna's schema."""
    name = f"norml_test_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(database_url, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    base, _, _ = database_url.rpartition("/")
    yield f"{base}/{name}"
    with psycopg.connect(database_url, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.mark.slow
def test_two_sweep_commands_share_one_postgres_study(fresh_database, tmp_path):
    def sweep(out, workers):
        cmd = [
            sys.executable,
            "-m",
            "norml.cli",
            "sweep",
            "--env",
            "point-shaped",
            "--algo",
            "norml",
            "--trials",
            "6",
            "--workers",
            str(workers),
            "--seed",
            "3",
            "--study",
            "shared",
            "--storage",
            fresh_database,
            "--out",
            str(out),
            *TINY,
        ]
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    machines = [sweep(tmp_path / "a", 2), sweep(tmp_path / "b", 1)]  # started together
    outputs = [m.communicate(timeout=600) for m in machines]
    for m, (_, err) in zip(machines, outputs, strict=True):
        assert m.returncode == 0, err

    study = optuna.load_study(study_name="shared", storage=fresh_database)
    trials = study.get_trials()
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert sorted(t.number for t in complete) == [0, 1, 2, 3, 4, 5]
    # at most one surplus trial per other machine, marked pruned, never run
    assert all(t.state == optuna.trial.TrialState.PRUNED for t in trials if t.number > 5) and len(trials) <= 7
    # each trial ran once, on one machine, in that machine's own trial directory
    ran = {m: {int(p.name) for p in (tmp_path / m / "trials").iterdir()} for m in ("a", "b")}
    assert not ran["a"] & ran["b"] and ran["a"] | ran["b"] >= {0, 1, 2, 3, 4, 5} and ran["a"] and ran["b"]
    # the seeded random sampler gives trial n the same values, whichever machine ran it
    from norml.presets import resolve_config
    from norml.sweep import _distributions, default_space, make_sampler

    base = resolve_config("point-shaped", "norml", {}, {"seed": 3})
    alone = optuna.create_study(sampler=make_sampler("random", 3, worker=0))
    expected = [alone.ask(_distributions(optuna, default_space(base))).params for _ in range(6)]
    assert [t.params for t in sorted(complete, key=lambda t: t.number)] == expected


def test_schema_race_is_retried_other_errors_are_not(monkeypatch):
    if optuna is None:
        pytest.skip("optuna is not installed")
    from norml import sweep

    calls = []

    class Storage:
        def __init__(self, url):
            calls.append(url)
            if len(calls) < 3:
                raise RuntimeError(
                    "(psycopg.errors.UniqueViolation) duplicate key value violates unique constraint "
                    '"pg_type_typname_nsp_index"'
                )

    monkeypatch.setattr(optuna.storages, "RDBStorage", Storage)
    monkeypatch.setattr(time, "sleep", lambda s: None)
    assert isinstance(sweep._open_database(optuna, "postgresql://x/y"), Storage) and len(calls) == 3

    def refuse(url):
        calls.append(url)
        raise RuntimeError("connection refused")

    calls.clear()
    monkeypatch.setattr(optuna.storages, "RDBStorage", refuse)
    with pytest.raises(sweep.SweepError, match="cannot open storage 'postgresql://x/y': connection refused"):
        sweep.open_storage("postgresql://x/y", None)
    assert len(calls) == 1
