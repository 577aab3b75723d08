"""`norml experiment`: trains what a figure needs, resumes, and draws."""

import json

from norml.cli import main
from norml.experiments import EXPERIMENTS, run_experiment


def test_every_paper_figure_has_an_experiment():
    assert {"fig3a", "fig3b", "fig3c", "fig3d", "fig4", "fig5b", "fig6a", "fig6b", "fig7"} <= set(EXPERIMENTS)
    assert set(EXPERIMENTS["fig3a"].algos) == {"dr", "maml", "maml-offset", "maml-laf", "norml"}


def test_every_locomotion_family_has_its_experiment():
    # experiments.py spells the families out (it stays free of JAX); presets owns the list
    from norml.presets import LOCOMOTION_FAMILIES

    families = {name for name, e in EXPERIMENTS.items() if e.env in LOCOMOTION_FAMILIES}
    assert families == set(LOCOMOTION_FAMILIES)
    assert all(EXPERIMENTS[f].env == f and EXPERIMENTS[f].algos == ("norml", "dr") for f in families)


def test_experiment_trains_resumes_and_draws(tmp_path):
    logs = []
    run_experiment("fig4", tmp_path / "e", iterations=4, log=logs.append)
    assert any("norml: training" in line for line in logs)
    for algo in ("norml", "maml-laf"):
        config = json.loads((tmp_path / "e" / algo / "seed_0" / "config.json").read_text())["config"]
        assert config["iterations"] == 4 and config["algo"] == algo
    assert (tmp_path / "e" / "figures" / "trajectories_point-shaped.png").exists()
    assert (tmp_path / "e" / "figures" / "report.md").exists()
    logs.clear()
    run_experiment("fig4", tmp_path / "e", iterations=4, log=logs.append)  # everything done: nothing retrains
    assert any("norml: done" in line for line in logs) and not any("training" in line for line in logs)


def test_unknown_experiment_is_one_line_exit_2(capsys):
    assert main(["experiment", "fig99"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown experiment 'fig99'" in err[0]
