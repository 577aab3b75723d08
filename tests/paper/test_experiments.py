"""`norml experiment`: trains what a figure needs, resumes, and draws."""

import json
from pathlib import Path

import pytest

from norml.cli import main
from norml_paper.experiments import EXPERIMENTS, Experiment, ExperimentError, experiment_config, run_experiment

ROOT = Path(__file__).resolve().parents[2]


def test_every_paper_figure_has_an_experiment():
    assert {"fig3a", "fig3b", "fig3c", "fig3d", "fig4", "fig5b", "fig6a", "fig6b", "fig7"} <= set(EXPERIMENTS)
    assert set(EXPERIMENTS["fig3a"].algos) == {"dr", "maml", "maml-offset", "maml-laf", "norml"}


def test_every_locomotion_family_has_its_experiment():
    # experiments.py spells the families out (it stays free of JAX); presets owns the list
    from norml.presets import LOCOMOTION_FAMILIES

    assert set(LOCOMOTION_FAMILIES) <= set(EXPERIMENTS)
    assert all(EXPERIMENTS[f].env == f for f in LOCOMOTION_FAMILIES)


@pytest.mark.slow
def test_experiment_trains_resumes_and_draws(tmp_path, capsys, tiny_fig4):
    out = tmp_path / "e"
    argv = ["experiment", tiny_fig4, "--out", str(out), "--iterations", "4", "--rollout-counts", "1,3"]
    assert main(argv) == 0
    assert "norml: training" in capsys.readouterr().out
    for algo in ("norml", "maml-laf"):
        config = json.loads((out / algo / "seed_0" / "config.json").read_text())["config"]
        assert config["iterations"] == 4 and config["algo"] == algo
    assert (out / "figures" / "trajectories_point-shaped.png").exists()
    assert (out / "figures" / "report.md").exists()
    counts = json.loads((out / "figures" / "rollout_counts_point-shaped.json").read_text())
    assert counts["rollout_counts"] == [1, 3]  # the flag's K, not the paper's six
    logs = []
    run_experiment(tiny_fig4, out, iterations=4, log=logs.append, rollout_counts=(2,))  # everything done
    assert any("norml: done" in line for line in logs) and not any("training" in line for line in logs)
    counts = json.loads((out / "figures" / "rollout_counts_point-shaped.json").read_text())
    assert counts["rollout_counts"] == [2]


def test_bad_rollout_counts_stop_the_experiment_before_it_trains(tmp_path, capsys):
    for text in ("0", "1,x"):
        assert main(["experiment", "fig4", "--out", str(tmp_path / "e"), "--rollout-counts", text]) == 2
        err = capsys.readouterr().err
        assert err.startswith("norml: error: --rollout-counts") and err.count("\n") == 1, err
    assert not (tmp_path / "e").exists()
    for counts in ((), (1, 0), (2.5,)):  # the library refuses them too, before anything trains
        with pytest.raises(ExperimentError, match="rollout counts must be integers >= 1"):
            run_experiment("fig4", tmp_path / "e", rollout_counts=counts)
    assert not (tmp_path / "e").exists()


def test_unknown_experiment_is_one_line_exit_2(capsys):
    assert main(["experiment", "fig99"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown experiment 'fig99'" in err[0]


def test_oracles_are_trainings_of_dr_on_one_held_out_task():
    from norml.presets import resolve_config
    from norml_paper.experiments import experiment_units, training_config

    exp = EXPERIMENTS["hopper-reverse"]
    assert exp.trainings == ("norml", "maml", "dr", "oracle-0", "oracle-1")
    assert ("oracle-1", 3) in experiment_units(exp) and len(experiment_units(exp, (0, 1))) == 10
    algo, fields = training_config("oracle-1")
    assert (algo, fields) == ("dr", {"single_task": 1})
    config = experiment_config(exp, "oracle-1")
    assert (config.single_task, config.eval_tasks, config.iterations) == (1, 2, 100)
    assert config == resolve_config(exp.env, "dr", overrides={"iterations": 100, "single_task": 1})
    assert training_config("norml") == ("norml", {})


def test_a_trainings_own_fields_reach_it_alone_and_the_callers_win():
    exp = EXPERIMENTS["walker-reverse-alpha1"]
    norml = experiment_config(exp, "norml")
    assert (norml.inner_lr_type, norml.inner_lr_init, norml.iterations) == ("fixed", 1.0, 300)
    for name in ("dr", "oracle-0"):  # DR's alpha stays 0: the step it never takes
        assert experiment_config(exp, name).inner_lr_init == 0.0
    assert experiment_config(exp, "norml", {"inner_lr_init": 0.5, "iterations": 7}).inner_lr_init == 0.5
    with pytest.raises(ExperimentError, match="has no training nrml"):
        Experiment("x", "x", exp.env, ("norml",), training_overrides={"nrml": {"inner_lr_init": 1.0}})


@pytest.mark.parametrize(
    "name, folder, trainings",
    [
        ("walker-reverse-alpha1", "walker-reverse-alpha1", ("norml", "dr", "oracle-0", "oracle-1")),
        ("hopper-reverse-alpha1", "hopper-reverse-alpha1", ("norml",)),
        ("hopper-reverse-alpha1", "hopper-reverse-300", ("dr", "oracle-0", "oracle-1")),  # its bounds
        ("cartpole-discount", "cartpole-discount", ("norml",)),
    ],
)
def test_the_committed_results_are_what_their_experiment_trains(name, folder, trainings):
    # results/FOLDER was trained by `norml train` commands (its PLAN.md); the experiment repeats them.
    # The committed config is read as a resume reads it: a field added since reads as its default.
    from norml.run_dir import read_config

    results = ROOT / "results" / folder
    for training in trainings:
        committed = read_config(results / training / "seed_0").to_dict()
        expected = experiment_config(EXPERIMENTS[name], training).replace(seed=0).to_dict()
        assert expected == committed, training


def test_experiment_errors_are_norml_errors_and_the_rollout_counts_default_to_the_papers():
    import inspect

    from norml.errors import NormlError

    assert issubclass(ExperimentError, NormlError) and issubclass(ExperimentError, ValueError)
    # None: norml.figures' default K (the paper's), as `norml experiment` passes without the flag
    assert inspect.signature(run_experiment).parameters["rollout_counts"].default is None
