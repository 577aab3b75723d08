"""`norml sweep`: a 3-trial sweep with 2 workers sharing one local storage, failed trials, errors."""

import csv
import importlib
import json
import sys

import pytest

from norml.cli import main
from norml.errors import NonFiniteError

try:
    import optuna
except ImportError:
    optuna = None
needs_optuna = pytest.mark.skipif(optuna is None, reason="optuna is not installed (pip install 'norml[sweep]')")
# The real sweep (3 tiny trainings in 2 spawned workers, then 1 iteration of the best config) takes
# ~60 s on a 2-core CPU, and the Python API's 2 trials ~30 s: those tests are marked slow; the rest
# fake the training and take ~3 s.

TINY = ["--iterations", "4", "--num-tasks", "2", "--rollouts-per-task", "2", "--eval-tasks", "2", "--eval-every", "2"]


def _journal(out):
    from optuna.storages.journal import JournalFileBackend

    return optuna.storages.JournalStorage(JournalFileBackend(str(out / "study.journal")))


# The tests of the module's sweep (3 trials in 2 spawned workers) run on one xdist worker (`--dist loadgroup`),
# so that the module fixture is built once.
SWEEP_GROUP = pytest.mark.xdist_group("sweep-study")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """One real sweep: 3 trials of tiny point-shaped norml runs, 2 spawned workers, one journal."""
    out = tmp_path_factory.mktemp("sweep") / "s"
    code = main(
        [
            "sweep",
            "--env",
            "point-shaped",
            "--algo",
            "norml",
            "--trials",
            "3",
            "--workers",
            "2",
            "--seed",
            "5",
            "--out",
            str(out),
            *TINY,
        ]
    )
    return code, out


@pytest.mark.slow
@needs_optuna
@SWEEP_GROUP
def test_two_workers_fill_one_study(sweep, capsys):
    code, out = sweep
    assert code == 0
    study = optuna.load_study(study_name="point-shaped-norml", storage=_journal(out))
    trials = study.get_trials()
    assert [t.number for t in trials] == [0, 1, 2]  # exactly N trials, no surplus
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in trials)
    params = [tuple(sorted(t.params.items())) for t in trials]
    assert len(set(params)) == 3 and all(set(t.params) == {"outer_lr", "inner_lr_init", "log_std_init"} for t in trials)
    for t in trials:  # the paper's ranges around the norml preset (alpha 10, beta 6e-3, log-std -0.75)
        assert 6e-4 <= t.params["outer_lr"] <= 6e-2 and 1.0 <= t.params["inner_lr_init"] <= 100.0
        assert -2.25 <= t.params["log_std_init"] <= 0.75
        # the objective is the trial run's last held-out post-adaptation return
        run = out / "trials" / f"{t.number:03d}"
        rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
        assert rows[-1]["iteration"] == 4 and t.value == rows[-1]["eval_post_return"]
        config = json.loads((run / "config.json").read_text())["config"]
        assert {k: config[k] for k in t.params} == t.params and config["seed"] == 5 and config["num_tasks"] == 2
    # the seeded random sampler: trial n's parameters depend on (seed, n) only, not on the workers
    from norml.presets import resolve_config
    from norml.sweep.space import _distributions, default_space, make_sampler

    base = resolve_config("point-shaped", "norml", {}, {"seed": 5})
    alone = optuna.create_study(sampler=make_sampler("random", 5, worker=7))
    assert [alone.ask(_distributions(optuna, default_space(base))).params for _ in trials] == [t.params for t in trials]

    with open(out / "trials.csv") as handle:
        table = list(csv.DictReader(handle))
    best = max(trials, key=lambda t: t.value)
    assert [int(r["number"]) for r in table] == [t.number for t in sorted(trials, key=lambda t: -t.value)]
    assert float(table[0]["objective"]) == best.value
    best_config = json.loads((out / "best_config.json").read_text())
    assert {k: best_config[k] for k in best.params} == best.params and best_config["env"] == "point-shaped"


@pytest.mark.slow
@needs_optuna
@SWEEP_GROUP
def test_best_config_trains(sweep, tmp_path, capsys):
    _, out = sweep
    run = tmp_path / "best"
    code = main(
        [
            "train",
            "--env",
            "point-shaped",
            "--algo",
            "norml",
            "--config",
            str(out / "best_config.json"),
            "--iterations",
            "1",
            "--out",
            str(run),
            "--quiet",
        ]
    )
    assert code == 0, capsys.readouterr().err
    trained = json.loads((run / "config.json").read_text())["config"]
    best = json.loads((out / "best_config.json").read_text())
    assert trained == {**best, "iterations": 1}


@pytest.mark.slow
@needs_optuna
@SWEEP_GROUP
def test_rerun_adds_nothing_to_a_full_study(sweep, capsys):
    _, out = sweep
    capsys.readouterr()
    code = main(
        ["sweep", "--env", "point-shaped", "--algo", "norml", "--trials", "3", "--seed", "5", "--out", str(out), *TINY]
    )
    stdout = capsys.readouterr().out
    assert code == 0 and "3 already in the study" in stdout and "best: trial" in stdout
    assert len(optuna.load_study(study_name="point-shaped-norml", storage=_journal(out)).trials) == 3


@needs_optuna
def test_failed_and_nonfinite_trials_do_not_stop_the_sweep(tmp_path, monkeypatch, capsys):
    train_module = importlib.import_module("norml.training.train")

    outcomes = iter(["diverge", float("nan"), 1.5, 0.5])

    def fake_train(config, out_dir, **kwargs):
        outcome = next(outcomes)
        if outcome == "diverge":
            raise NonFiniteError("non-finite value in the outer loss at iteration 1")
        return train_module.TrainResult(out_dir, None, metrics=[{"iteration": 1, "eval_post_return": outcome}])

    monkeypatch.setattr(train_module, "train", fake_train)
    out = tmp_path / "s"
    code = main(["sweep", "--env", "point-shaped", "--algo", "dr", "--trials", "4", "--out", str(out), *TINY])
    stdout = capsys.readouterr().out
    assert code == 0
    trials = optuna.load_study(study_name="point-shaped-dr", storage=_journal(out)).trials
    assert [t.state.name for t in trials] == ["FAIL", "FAIL", "COMPLETE", "COMPLETE"]
    assert "non-finite value" in trials[0].user_attrs["error"] and "non-finite" in trials[1].user_attrs["error"]
    assert all(set(t.params) == {"outer_lr", "log_std_init"} for t in trials)  # dr: alpha stays 0
    best = json.loads((out / "best_config.json").read_text())
    assert best["inner_lr_init"] == 0.0 and best["outer_lr"] == trials[2].params["outer_lr"]
    assert "best: trial 2, objective 1.5000" in stdout


@needs_optuna
def test_no_complete_trial_is_exit_1(tmp_path, monkeypatch, capsys):
    train_module = importlib.import_module("norml.training.train")

    def fake_train(config, out_dir, **kwargs):
        raise NonFiniteError("non-finite value in the meta-gradient at iteration 1")

    monkeypatch.setattr(train_module, "train", fake_train)
    out = tmp_path / "s"
    code = main(["sweep", "--env", "point-shaped", "--algo", "norml", "--trials", "2", "--out", str(out), *TINY])
    assert code == 1 and "no trial" in capsys.readouterr().err
    assert not (out / "best_config.json").exists() and (out / "trials.csv").exists()


def test_missing_optuna_says_how_to_install(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "optuna", None)  # import optuna raises ImportError
    code = main(["sweep", "--env", "point-shaped", "--algo", "norml", "--trials", "2", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "pip install 'norml[sweep]'" in err
    assert not (tmp_path / "s").exists()


@needs_optuna
@pytest.mark.parametrize(
    "extra, message",
    [
        (["--trials", "0"], "--trials must be >= 1"),
        (["--trials", "2", "--workers", "0"], "--workers must be >= 1"),
        (["--trials", "two"], "invalid int value: 'two'"),
        (["--trials", "2", "--env", "moon"], "unknown env 'moon'"),
        (["--trials", "2", "--algo", "reptile"], "unknown algorithm 'reptile'"),
        (["--trials", "2", "--storage", "sqlite:////nonexistent-dir/study.db"], "cannot open storage"),
        (["--trials", "2", "--range", "outer_lr=1e-2:1e-4"], "needs finite LOW < HIGH"),
        (["--trials", "2", "--range", "horizon=1:2"], "only outer_lr, inner_lr_init, log_std_init are swept"),
        (["--trials", "2", "--eval-every", "0"], "eval_every must be >= 1"),
        (["--trials", "2", "--outer-lr", "0.01", "--inner-lr-init", "1", "--log-std-init", "0"], "nothing to sweep"),
    ],
)
def test_bad_arguments_are_one_line_errors(extra, message, tmp_path, capsys):
    args = ["sweep", "--env", "point-shaped", "--algo", "norml", "--out", str(tmp_path / "s")]
    # later --env/--algo flags win, as in argparse
    code = main(args + extra)
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("norml: error: ") and err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "s").exists()  # nothing written


@pytest.mark.slow
@needs_optuna
def test_python_api_runs_a_study_and_returns_the_best_trial(tmp_path, capsys):
    """norml.sweep.run_study: 2 real trials of a tiny config, without the command line."""
    from norml.config import TrainConfig
    from norml.sweep import SweepError, run_study

    tiny = {"iterations": 2, "num_tasks": 2, "rollouts_per_task": 2, "eval_tasks": 2, "eval_every": 1}
    out = tmp_path / "api"
    result = run_study(
        "point-shaped",
        "norml",
        trials=2,
        out=out,
        seed=3,
        fields={**tiny, "log_std_init": -0.5},
        ranges={"outer_lr": (1e-3, 1e-2)},
        quiet=True,
    )
    assert capsys.readouterr().out == ""  # quiet: no progress lines
    assert result.study_name == "point-shaped-norml" and result.out == out
    assert [r.name for r in result.space] == ["outer_lr", "inner_lr_init"]  # log_std_init held fixed
    assert [row["state"] for row in result.rows] == ["COMPLETE", "COMPLETE"]
    assert result.rows[0]["objective"] >= result.rows[1]["objective"] == result.rows[1]["objective"]
    assert result.best == result.rows[0] and result.objective == result.rows[0]["objective"]
    best = result.best_config
    assert isinstance(best, TrainConfig) and best.to_dict() == json.loads((out / "best_config.json").read_text())
    assert 1e-3 <= best.outer_lr <= 1e-2 and best.log_std_init == -0.5 and best.iterations == 2 and best.seed == 3
    assert best.outer_lr == result.best["outer_lr"] and best.inner_lr_init == result.best["inner_lr_init"]
    # the objective is the best trial's last held-out post-adaptation return
    rows = [json.loads(line) for line in (out / "trials" / f"{result.best['number']:03d}" / "metrics.jsonl").open()]
    assert rows[-1]["eval_post_return"] == result.objective
    with pytest.raises(SweepError, match="range horizon=1:2: only outer_lr"):
        run_study("point-shaped", "norml", trials=2, out=tmp_path / "bad", ranges={"horizon": (1, 2)})
    with pytest.raises(SweepError, match="workers must be >= 1"):
        run_study("point-shaped", "norml", trials=2, out=tmp_path / "bad", workers=0)
    assert not (tmp_path / "bad").exists()


@needs_optuna
@pytest.mark.parametrize("reached_the_server", [False, True], ids=["lost-before-the-server", "reply-lost"])
@pytest.mark.parametrize("call", ["create_new_trial", "set_trial_param"])
def test_an_outage_while_a_trial_is_made_finishes_that_trial(call, reached_the_server, tmp_path, monkeypatch):
    # the database goes away once while the trial is created or its parameters are written: the
    # call is retried and the study holds one trial with all its parameters, not a RUNNING one
    # without them and another
    from types import SimpleNamespace

    from sqlalchemy.exc import OperationalError

    from norml.presets import resolve_config
    from norml.sweep.space import _distributions, default_space, make_sampler
    from norml.sweep.workers import Reconnecting, _ask

    storage = optuna.storages.InMemoryStorage()
    real = getattr(storage, call)
    failures = []

    def flaky(*args, **kwargs):
        # the first creation, or the first write of log_std_init, loses the connection
        if not failures and (call == "create_new_trial" or args[1] == "log_std_init"):
            failures.append(call)
            if reached_the_server:  # the call is in, its reply lost
                real(*args, **kwargs)
            raise OperationalError(call, {}, Exception("server closed the connection unexpectedly"))
        return real(*args, **kwargs)

    study = optuna.create_study(storage=storage, sampler=make_sampler("random", 3, worker=0))
    monkeypatch.setattr(storage, call, flaky)
    monkeypatch.setattr("norml.sweep.workers.time.sleep", lambda seconds: None)
    distributions = _distributions(optuna, default_space(resolve_config("point-shaped", "norml")))
    spec = SimpleNamespace(out_dir=str(tmp_path), trials=6)
    trial = _ask(study, spec, optuna, distributions, Reconnecting("postgresql://norml@db/study", seconds=60))
    assert failures == [call]
    [stored] = study.get_trials()
    assert stored.number == trial.number == 0 and stored.state == optuna.trial.TrialState.RUNNING
    assert set(stored.params) == set(distributions) and stored.params == trial.params
    assert all(distributions[name].low <= v <= distributions[name].high for name, v in stored.params.items())
