"""paper/scripts/family_table.py: per-seed held-out returns of the meta-policy, theta + offset, the adapted policy."""

import json

import pytest

from norml.cli import main
from norml.evaluation import evaluate_run


@pytest.mark.slow
def test_table_rows_are_the_evaluation_of_each_final_checkpoint(tmp_path, capsys, paper_script):
    tiny = ["--iterations", "3", "--num-tasks", "2", "--rollouts-per-task", "3", "--eval-every", "0", "--quiet"]
    tiny += ["--eval-tasks", "2", "--policy-hidden", "8", "--advantage-hidden", "8"]  # the table's evaluation: 2 tasks
    for algo in ("norml", "maml-laf"):
        out = tmp_path / "point-shaped" / algo
        assert main(["train", "--env", "point-shaped", "--algo", algo, "--seeds", "0,1", "--out", str(out), *tiny]) == 0
    table = paper_script("family_table")
    assert table.main([str(tmp_path), "--families", "point-shaped", "--json", str(tmp_path / "rows.json")]) == 0
    rows = json.loads((tmp_path / "rows.json").read_text())
    assert [(r["algo"], r["seed"]) for r in rows] == [("maml-laf", 0), ("maml-laf", 1), ("norml", 0), ("norml", 1)]
    # the same numbers as norml eval with K = E = rollouts_per_task
    run = tmp_path / "point-shaped" / "norml" / "seed_1"
    (result,) = evaluate_run(run, adapt_rollouts=(3,), score_episodes=3)["results"]
    assert (rows[3]["pre"], rows[3]["post"], rows[3]["offset_only"]) == (
        result["pre_return"],
        result["post_return"],
        result["offset_return"],
    )
    assert rows[0]["offset_only"] is None and rows[0]["offset_drift_cosine"] is None  # no offset without one
    assert -1.0 <= rows[3]["offset_drift_cosine"] <= 1.0 and rows[3]["offset_drift_ratio"] > 0
    printed = capsys.readouterr().out
    assert "| point-shaped | norml | 1 | 3 |" in printed
    assert "point-shaped norml, 2 seeds: post - pre" in printed and "post - offset only" in printed
    assert "point-shaped maml-laf, 2 seeds: post - pre" in printed


@pytest.mark.slow
def test_with_alpha_zero_the_offset_is_the_meta_policys_displacement(tmp_path, paper_script):
    # alpha = 0: the offset's outer gradient is theta's, and Adam from zero moments moves both
    # alike, so offset = theta - theta_0 up to float rounding (cosine 1, norm ratio 1)
    out = tmp_path / "point-shaped" / "maml-offset"
    fields = ["--iterations", "5", "--num-tasks", "2", "--rollouts-per-task", "3", "--eval-every", "0", "--quiet"]
    alpha = ["--inner-lr-init", "0", "--inner-lr-type", "fixed"]
    assert main(["train", "--env", "point-shaped", "--algo", "maml-offset", "--out", str(out), *fields, *alpha]) == 0
    cosine, ratio = paper_script("family_table").offset_against_drift(out)
    assert abs(cosine - 1.0) < 1e-5 and abs(ratio - 1.0) < 1e-5
    # with a real inner step (alpha = 0.3, second-order path) they part
    stepped = tmp_path / "point-shaped" / "stepped"
    alpha = ["--inner-lr-init", "0.3", "--inner-lr-type", "fixed"]
    assert (
        main(["train", "--env", "point-shaped", "--algo", "maml-offset", "--out", str(stepped), *fields, *alpha]) == 0
    )
    cosine, ratio = paper_script("family_table").offset_against_drift(stepped)
    assert cosine < 0.999 or abs(ratio - 1.0) > 1e-3
