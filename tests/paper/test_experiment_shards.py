"""`norml experiment NAME --shard I/N`: disjoint parts of an experiment's trainings, then a final pass."""

import json
import random
import shutil

import pytest

from norml import run_dir
from norml.cli import main
from norml.training.loggers import is_timing_key
from norml_paper.experiments import (
    EXPERIMENTS,
    ExperimentError,
    _seed_plan,
    experiment_units,
    run_experiment,
    shard_units,
)

ALGOS = ("maml-laf", "norml")  # fig4's algorithms, one seed (0) each


def _numbers(path):
    """A run directory's metrics rows without the fields that measure time."""
    return [{k: v for k, v in row.items() if not is_timing_key(k)} for row in run_dir.read_metrics(path)]


@pytest.mark.parametrize("units", [experiment_units(EXPERIMENTS["fig3a"]), experiment_units(EXPERIMENTS["fig4"])])
def test_shards_cover_every_training_exactly_once(units):
    for count in (1, 2, 3, 4, 7, len(units), len(units) + 3):
        shards = [shard_units(units, index, count) for index in range(count)]
        assert sorted(u for shard in shards for u in shard) == sorted(units)  # covering and disjoint
        sizes = [len(shard) for shard in shards]
        assert max(sizes) - min(sizes) <= 1  # round-robin: balanced
        shuffled = random.Random(count).sample(units, len(units))
        assert [shard_units(shuffled, index, count) for index in range(count)] == shards  # a pure function
    assert shard_units(units, 1, 2) == sorted(units)[1::2]


def test_shard_units_refuses_a_shard_that_does_not_exist():
    units = experiment_units(EXPERIMENTS["fig4"])
    for index, count in ((2, 2), (-1, 2), (0, 0)):
        with pytest.raises(ExperimentError, match="does not exist"):
            shard_units(units, index, count)


@pytest.mark.parametrize("shard", ["2/2", "-1/2", "0/0", "a/b", "1", "1/2/3", ""])
def test_a_bad_shard_is_one_line_exit_2(tmp_path, capsys, shard):
    assert main(["experiment", "fig4", "--out", str(tmp_path / "e"), f"--shard={shard}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--shard" in err[0]
    assert not (tmp_path / "e").exists()


def test_an_empty_shard_says_so_and_exits_0(tmp_path, capsys):
    assert main(["experiment", "fig4", "--out", str(tmp_path / "e"), "--shard", "5/8"]) == 0  # fig4 has 2
    assert "no trainings" in capsys.readouterr().out
    assert not (tmp_path / "e").exists()


def _fake_checkpoints(seed_path, steps):
    for step in steps:
        step_path = run_dir.step_dir(seed_path, step)
        step_path.mkdir(parents=True)
        for name in run_dir.CHECKPOINT_FILES:
            (step_path / name).write_text("")


def test_finished_seeds_stay_out_of_training_and_the_others_group_by_checkpoint(tmp_path):
    _fake_checkpoints(run_dir.seed_dir(tmp_path, 0), [2, 4])  # finished
    _fake_checkpoints(run_dir.seed_dir(tmp_path, 1), [2])  # cut after iteration 2
    _fake_checkpoints(run_dir.seed_dir(tmp_path, 2), [2])
    _fake_checkpoints(run_dir.seed_dir(tmp_path, 3), [3])
    run_dir.seed_dir(tmp_path, 4).mkdir()  # begun, no checkpoint yet
    done, groups = _seed_plan(tmp_path, [0, 1, 2, 3, 4, 5], iterations=4)
    assert done == [0]
    assert groups == [(None, [4, 5]), (2, [1, 2]), (3, [3])]


@pytest.mark.slow
def test_shards_then_a_final_pass_equal_an_unsharded_run(tmp_path, capsys, tiny_fig4):
    shared = tmp_path / "shared"
    for shard in ("0/2", "1/2"):
        assert main(["experiment", tiny_fig4, "--out", str(shared), "--iterations", "2", "--shard", shard]) == 0
    out = capsys.readouterr().out
    assert "maml-laf: training 1 seed(s)" in out and "norml: training 1 seed(s)" in out
    assert "no figures" in out and not (shared / "figures").exists()  # a shard only trains
    seed_runs = [run_dir.seed_dir(shared / algo, 0) for algo in ALGOS]
    stamps = {p: (p / run_dir.METRICS).stat().st_mtime_ns for p in seed_runs}

    final = ["experiment", tiny_fig4, "--out", str(shared), "--iterations", "2", "--rollout-counts", "1"]
    assert main(final) == 0  # the final pass
    out = capsys.readouterr().out
    assert "maml-laf: done" in out and "norml: done" in out
    assert "training" not in out and "resuming" not in out  # it trains nothing
    assert stamps == {p: (p / run_dir.METRICS).stat().st_mtime_ns for p in seed_runs}
    assert (shared / "figures" / "trajectories_point-shaped.png").exists()
    assert (shared / "figures" / "report.md").exists()

    alone = run_experiment(tiny_fig4, tmp_path / "alone", iterations=2, log=lambda line: None, rollout_counts=(1,))
    assert sorted(alone["trained"]) == [("maml-laf", 0), ("norml", 0)]
    for algo in ALGOS:  # the same seeds and configs, one seed per program either way: bit for bit
        a, b = run_dir.seed_dir(shared / algo, 0), run_dir.seed_dir(tmp_path / "alone" / algo, 0)
        assert _numbers(a) == _numbers(b) and len(_numbers(a)) == 2
        assert run_dir.read_metadata(a)["config"] == run_dir.read_metadata(b)["config"]


@pytest.mark.slow
def test_the_final_pass_trains_only_unfinished_seeds(tmp_path, tiny_fig4):
    out, logs = tmp_path / "e", []
    common = dict(iterations=4, seeds=(0, 1), overrides={"checkpoint_every": 2}, log=logs.append, rollout_counts=(1,))
    # the units sorted: (maml-laf, 0), (maml-laf, 1), (norml, 0), (norml, 1); 4 shards, one each
    assert run_experiment(tiny_fig4, out, shard=(0, 4), **common)["trained"] == [("maml-laf", 0)]
    assert run_experiment(tiny_fig4, out, shard=(1, 4), **common)["trained"] == [("maml-laf", 1)]
    laf = out / "maml-laf"
    finished = _numbers(run_dir.seed_dir(laf, 1))
    shutil.rmtree(run_dir.step_dir(run_dir.seed_dir(laf, 1), 4))  # seed 1 cut after its checkpoint 2
    seed_0 = run_dir.seed_dir(laf, 0) / run_dir.METRICS
    stamp = seed_0.stat().st_mtime_ns
    logs.clear()

    result = run_experiment(tiny_fig4, out, **common)  # the final pass
    assert sorted(result["trained"]) == [("maml-laf", 1), ("norml", 0), ("norml", 1)]
    assert "maml-laf: seed(s) 0 done, skipped" in logs
    assert any(line.startswith("maml-laf: resuming from iteration 2 1 seed(s) (1)") for line in logs)
    assert any(line.startswith("norml: training 2 seed(s) (0, 1)") for line in logs)
    assert seed_0.stat().st_mtime_ns == stamp  # the finished seed is not retrained
    assert _numbers(run_dir.seed_dir(laf, 1)) == finished  # the resume redoes iterations 3-4 exactly
    assert json.loads((run_dir.seed_dir(laf, 1) / run_dir.CONFIG).read_text())["config"]["seed"] == 1
    assert (out / "figures" / "report.md").exists()
