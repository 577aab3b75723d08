"""`norml sweep --storage postgresql://...`: workers of two separate sweep commands (two "machines")
share one study on a real PostgreSQL server, starting together on a fresh database; a sweep
whose server is stopped and started again mid-study ends with exactly its N complete trials, and
one whose server stays down ends, after the retry bound, with an error naming the database.

The server is NORML_TEST_DATABASE_URL when set (a database the test may create tables in), or a
throwaway cluster started with PostgreSQL's own initdb / pg_ctl when they are installed (as the
`postgres` user when the tests run as root). Without either, or without the psycopg driver
(pip install 'norml[postgres]'), the tests are skipped with the reason; the restart tests need the
throwaway cluster (they stop its server).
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


class Cluster:
    """A throwaway PostgreSQL cluster (initdb, then pg_ctl start/stop: a test may restart it)."""

    def __init__(self):
        if optuna is None or psycopg is None:
            pytest.skip("needs optuna and psycopg (pip install 'norml[postgres]')")
        self.initdb, self.pg_ctl = _pg_bin("initdb"), _pg_bin("pg_ctl")
        if not (self.initdb and self.pg_ctl):
            pytest.skip("no PostgreSQL server: set NORML_TEST_DATABASE_URL or install postgresql")
        self.prefix = []
        if os.geteuid() == 0:  # initdb refuses to run as root
            try:
                pwd.getpwnam("postgres")
            except KeyError:
                pytest.skip("running as root and there is no 'postgres' user to run the server")
            self.prefix = ["runuser", "-u", "postgres", "--"]
        # under /tmp itself: pytest's tmp_path is private to the test user, the server's user must reach it
        self.root = Path(tempfile.mkdtemp(prefix="norml-pg-"))
        if self.prefix:
            shutil.chown(self.root, "postgres")
        self.data, self.port = self.root / "data", _free_port()
        self.url = f"postgresql://norml@127.0.0.1:{self.port}/postgres"
        self._run(self.initdb, "-D", str(self.data), "-A", "trust", "-U", "norml")

    def _run(self, *cmd):
        done = subprocess.run([*self.prefix, *cmd], capture_output=True, text=True)
        assert done.returncode == 0, f"{cmd[0]} failed: {done.stderr or done.stdout}"

    def start(self):
        options = f"-p {self.port} -k {self.root} -c listen_addresses=127.0.0.1"
        self._run(self.pg_ctl, "-D", str(self.data), "-w", "-l", str(self.root / "server.log"), "-o", options, "start")

    def stop(self, mode="fast"):
        self._run(self.pg_ctl, "-D", str(self.data), "-w", "-m", mode, "stop")

    def remove(self):
        stop = [self.pg_ctl, "-D", str(self.data), "-m", "immediate", "stop"]
        subprocess.run([*self.prefix, *stop], capture_output=True)
        shutil.rmtree(self.root, ignore_errors=True)


@pytest.fixture(scope="module")
def database_url():
    if optuna is None or psycopg is None:
        pytest.skip("needs optuna and psycopg (pip install 'norml[postgres]')")
    given = os.environ.get("NORML_TEST_DATABASE_URL")
    if given:
        yield given
        return
    cluster = Cluster()
    try:
        cluster.start()
        yield cluster.url
    finally:
        cluster.remove()


@pytest.fixture
def own_server():
    """A cluster of this test's own, which it may stop and start (not NORML_TEST_DATABASE_URL's)."""
    cluster = Cluster()
    try:
        cluster.start()
        yield cluster
    finally:
        cluster.remove()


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


def _sweep_command(storage, out, workers, *more):
    return [
        *(sys.executable, "-m", "norml.cli", "sweep", "--env", "point-shaped", "--algo", "norml"),
        *("--trials", "6", "--workers", str(workers), "--seed", "3", "--storage", storage, "--out", str(out)),
        *more,
        *TINY,
    ]


@pytest.mark.slow
def test_two_sweep_commands_share_one_postgres_study(fresh_database, tmp_path):
    def sweep(out, workers):
        cmd = _sweep_command(fresh_database, out, workers, "--study", "shared")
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
    from norml.sweep.space import _distributions, default_space, make_sampler

    base = resolve_config("point-shaped", "norml", {}, {"seed": 3})
    alone = optuna.create_study(sampler=make_sampler("random", 3, worker=0))
    expected = [alone.ask(_distributions(optuna, default_space(base))).params for _ in range(6)]
    assert [t.params for t in sorted(complete, key=lambda t: t.number)] == expected


def test_schema_race_is_retried_other_errors_are_not(monkeypatch):
    if optuna is None:
        pytest.skip("optuna is not installed")
    from norml import sweep
    from norml.sweep import workers

    calls = []

    class Storage:
        def __init__(self, url, **kwargs):
            calls.append(url)
            if len(calls) < 3:
                raise RuntimeError(
                    "(psycopg.errors.UniqueViolation) duplicate key value violates unique constraint "
                    '"pg_type_typname_nsp_index"'
                )

    monkeypatch.setattr(optuna.storages, "RDBStorage", Storage)
    monkeypatch.setattr(time, "sleep", lambda s: None)
    assert isinstance(workers._open_database(optuna, "postgresql://x/y"), Storage) and len(calls) == 3

    def refuse(url, **kwargs):
        calls.append(url)
        raise RuntimeError("connection refused")

    calls.clear()
    monkeypatch.setattr(optuna.storages, "RDBStorage", refuse)
    with pytest.raises(sweep.SweepError, match="cannot open storage 'postgresql://x/y': connection refused"):
        sweep.open_storage("postgresql://x/y", None)
    assert len(calls) == 1


def _trial_states(url):
    """The states of the trials in the database at `url` ([] before Optuna created its tables)."""
    try:
        with psycopg.connect(url, connect_timeout=5) as conn:
            return [row[0] for row in conn.execute("SELECT state FROM trials")]
    except psycopg.Error:
        return []


def _wait_for(what, ready, process, timeout=600):
    """Poll `ready()` until true; fails when `process` exits first or after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while not ready():
        assert process.poll() is None, f"the sweep exited ({process.returncode}) before {what}"
        assert time.monotonic() < deadline, f"no {what} within {timeout} s"
        time.sleep(0.5)


@pytest.mark.slow
def test_sweep_survives_a_server_restart(own_server, tmp_path):
    out, err = tmp_path / "stdout", tmp_path / "stderr"
    cmd = _sweep_command(own_server.url, tmp_path / "sweep", 2, "--storage-retry", "600")
    with open(out, "w") as stdout, open(err, "w") as stderr:
        sweep = subprocess.Popen(cmd, stdout=stdout, stderr=stderr, text=True)
    try:
        # both workers with a trial (training it, or still writing its parameters: a trial loads
        # its programs from the compilation cache in a fraction of a second), so the outage meets
        # trainings and, often, a trial being made (test_sweep.py tests that case on its own)
        _wait_for("two running trials", lambda: _trial_states(own_server.url).count("RUNNING") == 2, sweep)
        own_server.stop()
        # down until a worker has met the outage (a trial ending: its result cannot be told)
        _wait_for("a worker retrying", lambda: "lost the database" in err.read_text(), sweep)
        time.sleep(2)  # a few failed retries
        own_server.start()
        assert sweep.wait(timeout=900) == 0, err.read_text()
    finally:
        if sweep.poll() is None:
            sweep.kill()
    assert f"lost the database {own_server.url!r}; retrying for up to 600 s" in err.read_text()
    study = optuna.load_study(study_name="point-shaped-norml", storage=own_server.url)
    trials = study.get_trials()
    states = [(t.number, t.state.name, t.user_attrs.get("error")) for t in trials]
    assert [t.number for t in trials if t.state == optuna.trial.TrialState.COMPLETE] == [0, 1, 2, 3, 4, 5], (
        states,
        err.read_text()[-2000:],
    )
    assert len(trials) == 6, states  # the restart left no trial failed or running
    assert "best: trial" in out.read_text()


@pytest.mark.slow
def test_a_server_that_stays_down_ends_the_sweep_with_an_error(own_server, tmp_path):
    err = tmp_path / "stderr"
    cmd = _sweep_command(own_server.url, tmp_path / "sweep", 1, "--storage-retry", "5")
    with open(err, "w") as stderr:
        sweep = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=stderr, text=True)
    try:
        _wait_for("a running trial", lambda: "RUNNING" in _trial_states(own_server.url), sweep)
        own_server.stop()
        _wait_for("a worker retrying", lambda: "lost the database" in err.read_text(), sweep)
        met = time.monotonic()
        code = sweep.wait(timeout=120)
        waited = time.monotonic() - met
    finally:
        if sweep.poll() is None:
            sweep.kill()
    assert code == 2 and waited < 60, (code, waited)  # the 5 s bound, then the error
    last = err.read_text().strip().splitlines()[-1]
    assert last.startswith(f"norml: error: the database {own_server.url!r} has been unreachable for "), last
    assert "giving up" in last


def test_no_server_at_the_start_is_waited_for_then_an_error(tmp_path):
    if optuna is None or psycopg is None:
        pytest.skip("needs optuna and psycopg (pip install 'norml[postgres]')")
    from norml.sweep import SweepError, open_storage

    url = f"postgresql://norml:secret@127.0.0.1:{_free_port()}/postgres"  # nothing listens there
    start = time.monotonic()
    with pytest.raises(
        SweepError, match=r"the database 'postgresql://norml:\*\*\*@127.*unreachable for \d+ s; giving up"
    ):
        open_storage(url, tmp_path, retry_seconds=2)
    assert time.monotonic() - start < 30
