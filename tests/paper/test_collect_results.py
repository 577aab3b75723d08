"""paper/scripts/collect_results.py: results/ keeps what the figures, the claims and a resume need."""

import json

import pytest

from norml.cli import main
from norml_paper.experiments import run_experiment


@pytest.mark.slow
def test_collected_results_redraw_check_claims_and_resume(tmp_path, paper_script, tiny_fig4):
    run_experiment(
        tiny_fig4,
        tmp_path / "fig4",
        iterations=4,
        log=lambda m: None,
        overrides={"checkpoint_every": 2, "keep_checkpoints": 2},
        rollout_counts=(1,),
    )
    collect = paper_script("collect_results")
    assert collect.main([str(tmp_path / "fig4"), "--into", str(tmp_path / "results"), "--commit", "abc123"]) == 0
    out = tmp_path / "results" / "fig4"
    run = out / "norml" / "seed_0"
    # only the latest checkpoint, no TensorBoard files
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["latest", "step_000004"]
    assert not (run / "tensorboard").exists() and (tmp_path / "fig4" / "norml" / "seed_0" / "tensorboard").exists()
    assert (out / "figures" / "summary.json").exists() and (out / "figures" / "report.md").exists()
    assert not list((out / "figures").glob("*.png"))
    provenance = json.loads((out / "PROVENANCE.json").read_text())
    assert provenance["code_commit"] == "abc123" and set(provenance["runs"]) == {"norml/seed_0", "maml-laf/seed_0"}
    # the copy redraws the trajectories and feeds the claims table
    assert main(["figures", str(out), "--out", str(tmp_path / "redrawn"), "--rollout-counts", "1"]) == 0
    redrawn = json.loads((tmp_path / "redrawn" / "trajectories_point-shaped.json").read_text())
    original = json.loads((tmp_path / "fig4" / "figures" / "trajectories_point-shaped.json").read_text())
    assert (
        redrawn["runs"][0]["panels"]["fine_tuned"]["returns"] == original["runs"][0]["panels"]["fine_tuned"]["returns"]
    )
    assert main(["claims", str(tmp_path / "results")]) == 0
    # and a run continues from its collected checkpoint
    assert main(["train", "--resume", str(run), "--iterations", "6", "--quiet"]) == 0
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == list(range(1, 7))


def _fake_run(root, keep, small_config):
    run = root / "exp" / "norml" / "seed_0"
    for step in ("step_000001", "step_000002"):
        (run / "checkpoints" / step).mkdir(parents=True)
        for name in ("arrays.npz", "meta.json"):  # a complete checkpoint, as far as the copy can tell
            (run / "checkpoints" / step / name).write_bytes(b"x")
    (run / "checkpoints" / "latest").write_text("step_000002")
    config = small_config(keep_checkpoints=keep)
    (run / "config.json").write_text(json.dumps({"config": config.to_dict()}))
    (run / "metrics.jsonl").write_text('{"iteration": 1}\n')
    (run / "tensorboard").mkdir()
    return run


@pytest.mark.parametrize(
    ("keep", "mode", "expected"),
    [
        (0, "auto", ["latest", "step_000001", "step_000002"]),
        (3, "auto", ["latest", "step_000002"]),
        (0, "latest", ["latest", "step_000002"]),
        (3, "all", ["latest", "step_000001", "step_000002"]),
    ],
)
def test_checkpoint_modes_choose_what_is_copied(tmp_path, keep, mode, expected, paper_script, small_config):
    _fake_run(tmp_path, keep, small_config)
    assert (
        paper_script("collect_results").main(
            [str(tmp_path / "exp"), "--into", str(tmp_path / "results"), "--checkpoints", mode]
        )
        == 0
    )
    copied = tmp_path / "results" / "exp" / "norml" / "seed_0"
    assert sorted(p.name for p in (copied / "checkpoints").iterdir()) == expected
    assert not (copied / "tensorboard").exists()


def test_a_symlinked_run_is_copied_for_real_and_a_link_loop_ends(tmp_path, paper_script, small_config):
    # fig7's norml is a link to fig6b's run: results/ must hold a real copy of it
    run = _fake_run(tmp_path / "fig6b", 3, small_config)
    exp = tmp_path / "fig7"
    (exp / "norml").mkdir(parents=True)
    (exp / "norml" / "seed_0").symlink_to(run, target_is_directory=True)
    (exp / "norml" / "seed_0_loop").symlink_to(exp, target_is_directory=True)  # a link back up the tree
    assert paper_script("collect_results").main([str(exp), "--into", str(tmp_path / "results")]) == 0
    copied = tmp_path / "results" / "fig7" / "norml" / "seed_0"
    assert not copied.is_symlink() and (copied / "metrics.jsonl").read_text() == '{"iteration": 1}\n'
    assert sorted(p.name for p in (copied / "checkpoints").iterdir()) == ["latest", "step_000002"]
    text = (tmp_path / "results" / "fig7" / "PROVENANCE.json").read_text()
    provenance = json.loads(text)
    assert provenance["runs"] == ["norml/seed_0"]
    assert provenance["source"] == "fig7" and str(tmp_path) not in text  # no path of this machine


def test_a_run_that_cannot_be_read_stops_the_copy_with_one_line(tmp_path, paper_script, small_config, capsys):
    run = _fake_run(tmp_path, 3, small_config)
    (run.parent / "seed_1").mkdir()
    (run.parent / "seed_1" / "config.json").write_text("{not json")
    results = tmp_path / "results"
    assert paper_script("collect_results").main([str(tmp_path / "exp"), "--into", str(results)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("collect_results: error:") and "config.json is not valid JSON" in err, err
    assert err.count("\n") == 1 and not results.exists()  # nothing half-copied
