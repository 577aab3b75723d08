"""`norml figures`: files exist, and the data behind every plot is what the runs say."""

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from norml import run_dir
from norml.cli import main
from norml.figures import FiguresError, find_runs, learning_curve_data, make_figures, read_figure_data
from norml.learner import MetaLearner
from norml.statistics import bootstrap_band, interquartile_mean, interquartile_mean_ci, probability_of_improvement
from norml.training import checkpoint, train

SMALL = dict(
    seed=0,
    iterations=10,
    num_tasks=4,
    rollouts_per_task=5,
    eval_every=5,
    eval_tasks=4,
    checkpoint_every=5,
    keep_checkpoints=0,
    policy_hidden=(16, 16),
    advantage_hidden=(16, 16),
)


# The tests of the module's runs (three trainings) and of the figures drawn from them: one xdist
# worker runs them all (`--dist loadgroup`), so that each module fixture is built once.
RUNS_GROUP = pytest.mark.xdist_group("figures-runs")


@pytest.fixture(scope="module")
def runs(tmp_path_factory, small_config):
    """norml (2 seeds, laid out two levels down as ALGO/seed_S) and maml-laf (1 seed)."""
    root = tmp_path_factory.mktemp("runs")
    for algo, seed in (("norml", 0), ("norml", 1), ("maml-laf", 0)):
        train(small_config(SMALL, algo=algo, seed=seed), root / algo / f"seed_{seed}")
    return root


@pytest.fixture(scope="module")
def figs(runs, tmp_path_factory):
    out = tmp_path_factory.mktemp("figs") / "out"
    assert main(["figures", str(runs), "--out", str(out), "--rollout-counts", "1,3", "--seed", "7"]) == 0
    return out


def load(out, name):
    return json.loads((out / f"{name}.json").read_text())


def metrics(path):
    return [json.loads(line) for line in (path / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
@RUNS_GROUP
def test_every_supported_figure_is_drawn_and_the_rest_is_explained(figs):
    for name in ("learning_curves", "advantage", "trajectories", "rollout_counts"):
        for ext in ("png", "pdf", "json"):
            path = figs / f"{name}_point-shaped.{ext}"
            assert path.is_file() and path.stat().st_size > 0, path
    assert (figs / "learning_curves_point-shaped.png").read_bytes()[:4] == b"\x89PNG"
    assert (figs / "learning_curves_point-shaped.pdf").read_bytes()[:4] == b"%PDF"
    report = (figs / "report.md").read_text()
    for section in ("Learning curves", "Learned advantage", "Trajectories", "pitch", "adaptation rollouts"):
        assert section in report
    assert "skipped: no half-cheetah norml or dr runs" in report
    assert "no maml run with checkpoints: one curve only" in report
    assert not list(figs.glob("pitch_*"))


def eval_rows(path):
    return {r["iteration"]: r["eval_post_return"] for r in metrics(path) if "eval_post_return" in r}


@pytest.mark.slow
@RUNS_GROUP
def test_learning_curves_are_the_mean_and_bootstrap_band_over_seeds_of_the_eval_rows(runs, figs):
    data = load(figs, "learning_curves_point-shaped")
    norml = data["algorithms"]["norml"]
    assert norml["source"] == "eval_post_return" and norml["seeds"] == [0, 1]
    assert norml["iterations"] == [5, 10]
    rows = [eval_rows(runs / "norml" / f"seed_{s}") for s in (0, 1)]
    curves = np.array([[rows[s][it] for it in (5, 10)] for s in (0, 1)])
    mean, low, high = bootstrap_band(curves, 0.95)
    np.testing.assert_allclose(norml["mean"], curves.mean(axis=0))
    np.testing.assert_allclose(norml["band_low"], low)
    np.testing.assert_allclose(norml["band_high"], high)
    assert np.all(curves.min(0) <= low) and np.all(high <= curves.max(0))  # inside the seeds' range
    laf = data["algorithms"]["maml-laf"]
    assert laf["seeds"] == [0] and laf["band_low"] is None and laf["band_high"] is None  # one seed: no band
    assert set(data["algorithms"]) == {"norml", "maml-laf"}


@pytest.mark.slow
@RUNS_GROUP
def test_training_post_return_is_the_fallback_when_a_run_has_no_eval_rows(runs, tmp_path, small_config):
    config = small_config(SMALL, algo="maml", eval_every=0)
    run = tmp_path / "maml"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"config": config.to_dict()}))
    (run / "metrics.jsonl").write_text(
        "".join(json.dumps({"iteration": i, "post_return": -float(i)}) + "\n" for i in (1, 2, 3))
    )
    found = find_runs([run])
    d = learning_curve_data("point-shaped", {"maml": found})["algorithms"]["maml"]
    assert d["source"] == "post_return" and not d["held_out"]
    assert d["iterations"] == [1, 2, 3] and d["mean"] == [-1.0, -2.0, -3.0]
    out = tmp_path / "figs"
    result = make_figures([run], out)
    assert list(result["figures"]) == ["learning_curves_point-shaped"]  # nothing else without checkpoints
    report = (out / "report.md").read_text()
    assert "training post_return" in report
    assert [line.split(":")[0] for line in result["skipped"]] == [
        "advantage",
        "trajectories",
        "pitch",
        "film_strips",
        "rollout_counts",
        "adaptation",
    ]  # every checkpoint-based figure says why it is missing
    summary = json.loads((out / "summary.json").read_text())["envs"]["point-shaped"]["algorithms"]["maml"]
    assert summary["seeds"] == [] and summary["left_out"][0]["reason"] == "no held-out evaluation rows"


@pytest.mark.slow
@RUNS_GROUP
def test_advantage_curve_equals_a_psi_evaluated_directly(runs, figs, small_config):
    data = load(figs, "advantage_point-shaped")
    assert [(d["algo"], d["seed"]) for d in data["runs"]] == [("norml", 0), ("norml", 1), ("maml-laf", 0)]
    d = data["runs"][0]
    assert [c["iteration"] for c in d["checkpoints"]] == [5, 10]
    omega = np.deg2rad(np.asarray(d["omega_deg"]))
    assert len(omega) == 360 and d["omega_deg"][0] == 0.0 and d["omega_deg"][-1] == 359.0
    actions = np.stack([np.cos(omega), np.sin(omega)], -1)
    s_next = np.clip(actions, -2.0, 2.0)  # s = (0, 0), no rotation
    np.testing.assert_allclose(d["next_state"], s_next, atol=1e-6)
    learner = MetaLearner.from_config(small_config(SMALL, algo="norml"))
    for c in d["checkpoints"]:
        state, _ = checkpoint.load(run_dir.checkpoint_dir(runs / "norml" / "seed_0", c["iteration"]))
        direct = learner.advantage_net(
            state.params["advantage"],
            jnp.zeros((360, 2)),
            jnp.asarray(actions, jnp.float32),
            jnp.asarray(s_next, jnp.float32),
        )  # physical observations: the network normalizes them by the bound 2 itself
        np.testing.assert_allclose(c["advantage"], np.asarray(direct), rtol=1e-5, atol=1e-6)
        assert c["argmax_deg"] == d["omega_deg"][int(np.argmax(direct))]
        assert c["a0_minus_a180"] == pytest.approx(float(direct[0] - direct[180]), rel=1e-5, abs=1e-6)
    report = (figs / "report.md").read_text()
    assert "Cartesian" in report and "A(0 deg) - A(180 deg)" in report


@pytest.mark.slow
@RUNS_GROUP
def test_trajectories_start_at_the_origin_with_ten_per_policy(figs):
    data = load(figs, "trajectories_point-shaped")
    by_algo = {d["algo"]: d for d in data["runs"]}
    assert set(by_algo["norml"]["panels"]) == {"meta", "meta_offset", "fine_tuned"}
    assert set(by_algo["maml-laf"]["panels"]) == {"meta", "fine_tuned"}  # no offset to add
    for d in data["runs"]:
        assert d["seed"] == 0 and d["iteration"] == 10 and d["task_rotation"] == 0.0
        for panel in d["panels"].values():
            assert len(panel["paths"]) == 10 and len(panel["returns"]) == 10
            for path in panel["paths"]:
                p = np.asarray(path)
                assert p.shape == (11, 2)  # the start and H = 10 steps
                np.testing.assert_array_equal(p[0], [0.0, 0.0])
                assert np.all(np.abs(p) <= 2.0)
                assert np.all(np.linalg.norm(np.diff(p, axis=0), axis=1) <= math.sqrt(2) + 1e-5)  # clipped actions
                # shaped reward: the return is minus the summed distances of the visited positions to the goal
            rewards = [-np.linalg.norm(np.asarray(path)[1:] - [1.0, 0.0], axis=1).sum() for path in panel["paths"]]
            np.testing.assert_allclose(panel["returns"], rewards, rtol=1e-4)


@pytest.mark.slow
@RUNS_GROUP
def test_rollout_count_curve_has_one_point_per_count(figs):
    data = load(figs, "rollout_counts_point-shaped")
    assert data["rollout_counts"] == [1, 3] and data["seed"] == 7
    norml = data["algorithms"]["norml"]
    assert set(data["algorithms"]) == {"norml"}
    assert len(norml["post_mean"]) == len(norml["post_band_low"]) == len(norml["pre_mean"]) == 2
    assert len(norml["per_seed_post"]) == 2 and all(len(row) == 2 for row in norml["per_seed_post"])
    mean, low, high = bootstrap_band(np.array(norml["per_seed_post"]), 0.95)
    np.testing.assert_allclose(norml["post_mean"], np.mean(norml["per_seed_post"], axis=0))
    np.testing.assert_allclose(norml["post_band_low"], low)
    np.testing.assert_allclose(norml["post_band_high"], high)
    assert norml["band"].startswith("95 % percentile bootstrap") and all(r["iteration"] == 10 for r in norml["runs"])


@pytest.mark.slow
@RUNS_GROUP
def test_summary_gives_each_seeds_final_held_out_return_and_statistics_over_seeds(runs, figs):
    summary = load(figs, "summary")
    env = summary["envs"]["point-shaped"]
    assert "solve_threshold" not in env  # make_figures solves nothing without solve thresholds
    finals = {
        algo: [eval_rows(runs / algo / f"seed_{s}")[10] for s in seeds]
        for algo, seeds in (("norml", (0, 1)), ("maml-laf", (0,)))
    }
    norml, laf = env["algorithms"]["norml"], env["algorithms"]["maml-laf"]
    assert norml["seeds"] == [0, 1] and norml["iterations"] == [10, 10]
    np.testing.assert_allclose(norml["final_eval_post_return"], finals["norml"])
    assert norml["mean"] == pytest.approx(np.mean(finals["norml"]))
    assert norml["iqm"] == pytest.approx(interquartile_mean(finals["norml"]))
    ci = interquartile_mean_ci(finals["norml"], seed=summary["bootstrap"]["seed"])
    assert norml["iqm_ci95"] == pytest.approx([ci.low, ci.high])
    assert "solved" not in norml and "solve_fraction" not in norml
    assert laf["iqm_ci95"] is None and laf["final_eval_post_return"] == pytest.approx(
        finals["maml-laf"]
    )  # one seed: no CI
    improvement = env["probability_of_improvement"]["maml-laf"]
    wins = [1.0 if a > b else 0.5 if a == b else 0.0 for a in finals["norml"] for b in finals["maml-laf"]]
    assert improvement["estimate"] == pytest.approx(np.mean(wins))
    assert improvement["estimate"] == pytest.approx(probability_of_improvement(finals["norml"], finals["maml-laf"]))
    assert improvement["ci95"] is None and set(env["probability_of_improvement"]) == {"maml-laf"}
    report = (figs / "report.md").read_text()
    assert "## Final held-out return per seed" in report and "| NoRML vs NoRML w/o offset | " in report
    assert f"| NoRML | 1 | 10 | {finals['norml'][1]:.3f} |\n" in report  # the per-seed table, no "solved" column
    assert "solve" not in report.lower() and "Fig" not in report  # no paper rule of the reproduction's


def _fake_run(path, config):
    path.mkdir(parents=True)
    (path / "config.json").write_text(json.dumps({"config": config.to_dict()}))
    (path / "metrics.jsonl").write_text(json.dumps({"iteration": 1, "post_return": -1.0}) + "\n")
    return path


def test_cli_errors_are_one_line_with_exit_2(tmp_path, capsys, small_config):
    empty = tmp_path / "empty"
    empty.mkdir()
    run = _fake_run(tmp_path / "ok", small_config(SMALL, algo="norml"))
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text("{not json")
    a_file = tmp_path / "file"
    a_file.write_text("x")
    cases = [
        (["figures", str(empty), "--out", str(tmp_path / "o")], "no runs found"),
        (["figures", str(tmp_path / "missing"), "--out", str(tmp_path / "o")], "does not exist"),
        (["figures", str(broken), "--out", str(tmp_path / "o")], "config.json is not valid JSON"),
        (["figures", str(run), "--out", str(a_file)], "is not a directory"),
        (["figures", str(run), "--out", str(tmp_path / "o"), "--rollout-counts", "1,x"], "--rollout-counts"),
        (["figures", str(run), "--out", str(tmp_path / "o"), "--rollout-counts", "0"], "--rollout-counts"),
        (["figures", str(run)], "--out"),
    ]
    for argv, words in cases:
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("norml: error:") and words in err and err.count("\n") == 1, (argv, err)
    (run / "metrics.jsonl").write_text('{"iteration": 1}\nnot json\n{"iteration": 3}\n')
    assert main(["figures", str(run), "--out", str(tmp_path / "o")]) == 2
    assert "metrics.jsonl line 2" in capsys.readouterr().err


def test_the_default_rollout_counts_are_the_papers():
    import inspect

    from norml.figures import rollout_counts_or_default

    paper = (1, 2, 5, 10, 25, 50)  # Fig. 7's K
    assert rollout_counts_or_default(None) == paper
    assert rollout_counts_or_default([5, 1]) == (5, 1)  # given K are kept, in their order
    assert rollout_counts_or_default(np.array([2, 3])) == (2, 3)  # numpy integers are integers
    # the library entry point (and so the command, which passes None without the flag) defaults to it
    assert inspect.signature(make_figures).parameters["rollout_counts"].default is None


def test_make_figures_refuses_bad_rollout_counts_before_it_reads_or_writes(tmp_path):
    from norml.figures import FiguresError

    out = tmp_path / "figs"
    for counts in ((), (0,), (1, -2), (1.0,), (True,)):
        # the runs folder does not exist either: the K are checked first, and nothing is created
        with pytest.raises(FiguresError, match="rollout counts must be integers >= 1"):
            make_figures([tmp_path / "missing"], out, rollout_counts=counts)
    assert not out.exists()


@pytest.mark.slow
@RUNS_GROUP
def test_rollout_counts_norml_against_maml(runs, tmp_path, small_config):
    train(small_config(SMALL, algo="maml"), tmp_path / "maml")
    out = tmp_path / "figs"
    result = make_figures([runs / "norml", tmp_path / "maml"], out, rollout_counts=(1, 2))
    data = load(out, "rollout_counts_point-shaped")
    assert data["rollout_counts"] == [1, 2]
    assert set(data["algorithms"]) == {"norml", "maml"}
    for d in data["algorithms"].values():
        assert len(d["post_mean"]) == 2 and all(v is not None for v in d["post_mean"])
    assert (
        data["algorithms"]["maml"]["band"] == "none (one seed)" and data["algorithms"]["maml"]["post_band_low"] is None
    )
    assert "trajectories_point-shaped" in result["figures"]  # norml alone: the row without offset is missing
    assert "no maml-laf run with checkpoints" in (out / "report.md").read_text()


CHEETAH_TINY = dict(
    iterations=1,
    iterations_per_call=1,
    num_tasks=2,
    rollouts_per_task=2,
    eval_tasks=2,
    eval_every=0,
    checkpoint_every=1,
    horizon=12,
    policy_hidden=(8,),
    advantage_hidden=(8,),
)


@pytest.mark.slow
def test_cheetah_figures_pitch_and_film_strips_of_norml_against_dr(tmp_path, small_config):
    """Fig. 6b's pitch distribution and Fig. 6c's film strips, from one norml and one dr run."""
    from norml.figures.film import render_strip

    for algo in ("norml", "dr"):
        train(small_config(CHEETAH_TINY, env="halfcheetah-motor", algo=algo), tmp_path / "runs" / algo)
    out = tmp_path / "figs"
    result = make_figures([tmp_path / "runs"], out, rollout_counts=(1,))
    assert {"learning_curves_halfcheetah-motor", "pitch_halfcheetah-motor"} <= set(result["figures"])
    assert "pitch_halfcheetah-motor.json.gz" in result["figures"]["pitch_halfcheetah-motor"]  # per-step: gzipped
    assert not (out / "pitch_halfcheetah-motor.json").exists()
    data = read_figure_data(out, "pitch_halfcheetah-motor")
    assert set(data["algorithms"]) == {"norml", "dr"}
    for d in data["algorithms"].values():
        pitch = np.asarray(d["pitch"])
        assert 0 < len(pitch) <= 2 * 2 * 12  # valid steps of eval_tasks x rollouts x horizon
        assert d["mean"] == pytest.approx(pitch.mean()) and sum(d["histogram"]) == len(pitch)
    # the learning curve falls back to the training post_return: these runs never evaluated
    assert not load(out, "learning_curves_halfcheetah-motor")["algorithms"]["norml"]["held_out"]

    name = "film_strips_halfcheetah-motor"
    assert {f"{name}.png", f"{name}.pdf", f"{name}.json"} <= set(result["figures"][name])
    strips = load(out, name)
    assert set(strips["algorithms"]) == {"norml", "dr"}
    for d in strips["algorithms"].values():
        assert d["steps"][0] == 0 and d["steps"][-1] == d["episode_steps"] <= 12
        assert np.asarray(d["qpos"]).shape == (len(d["steps"]), 9)
    frames = render_strip(strips["algorithms"]["norml"])
    assert frames[0].shape == (240, 320, 3) and frames[0].std() > 20
    assert "## Gait on the swapped task, film strips" in (out / "report.md").read_text()


def test_every_figure_spec_has_a_unique_name_and_a_known_env_kind():
    from norml import envs
    from norml.figures import SPECS

    names = [spec.name for spec in SPECS]
    assert len(set(names)) == len(names)
    assert all(spec.kind is None or spec.kind in envs.FIGURE_KINDS for spec in SPECS)
    assert {spec.kind for spec in SPECS} == {None, *envs.FIGURE_KINDS}  # every kind has its figure


def _line_env():
    """A toy user env: a point on a line that should reach the task's goal in [-1, 1]."""
    from dataclasses import dataclass

    import jax

    from norml.envs import Env, StepResult

    @dataclass(frozen=True)
    class Line(Env):
        name = "toy-line"
        observation_size = 1
        action_size = 1
        horizon = 5
        discount = 0.9

        def sample_tasks(self, key, num_tasks):
            return jax.random.uniform(key, (num_tasks,), minval=-1.0, maxval=1.0)

        def heldout_tasks(self, num_tasks):
            return jnp.linspace(-1.0, 1.0, num_tasks)

        def reset(self, key, task):
            del key, task
            return jnp.zeros(1), jnp.zeros(1)

        def step(self, state, action, task):
            position = jnp.clip(state + 0.5 * jnp.clip(action, -1.0, 1.0), -2.0, 2.0)
            return StepResult(position, position, -jnp.abs(position[0] - task), jnp.zeros((), bool))

        def normalize_observation(self, observation):
            return observation / 2.0

    return Line()


@pytest.mark.slow
def test_a_user_env_without_figure_kinds_gets_the_generic_figures(tmp_path, small_config, monkeypatch):
    from norml import envs
    from norml.envs import registry

    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))  # the toy env goes with the test
    envs.register("toy-line", _line_env, description="a test's 1-D point", replace=True)
    tiny = dict(iterations=2, num_tasks=2, rollouts_per_task=2, eval_every=2, eval_tasks=2, checkpoint_every=2)
    config = small_config(SMALL, tiny, env="toy-line", algo="norml")  # learned advantage, checkpoints
    train(config, tmp_path / "runs" / "norml")
    out = tmp_path / "figs"
    result = make_figures([tmp_path / "runs"], out, rollout_counts=(1,))
    assert set(result["figures"]) == {"learning_curves_toy-line", "rollout_counts_toy-line", "adaptation_toy-line"}
    for name in result["figures"]:
        assert all((out / f"{name}.{ext}").is_file() for ext in ("png", "pdf", "json"))
    assert not [p for p in out.iterdir() if p.name.startswith(("advantage_", "trajectories_", "pitch_", "film_"))]
    assert [line.split(":")[0] for line in result["skipped"]] == ["advantage", "trajectories", "pitch", "film_strips"]
    assert "### toy-line" in (out / "report.md").read_text()
    assert (out / "summary.json").is_file()


def test_reports_name_runs_relative_to_the_folder_they_were_found_in(tmp_path, small_config):
    exp = tmp_path / "machine" / "exp"
    for algo in ("norml", "dr"):
        run = exp / algo / "seed_0"
        run.mkdir(parents=True)
        config = small_config(SMALL, algo=algo)
        (run / "config.json").write_text(json.dumps({"config": config.to_dict()}))
        rows = [
            {"iteration": i, "pre_return": -1.0, "post_return": -1.0, "eval_post_return": -float(i)} for i in (5, 10)
        ]
        (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (tmp_path / "linked").mkdir()
    (tmp_path / "linked" / "norml").symlink_to(exp / "norml", target_is_directory=True)

    assert [r.name for r in find_runs([exp])] == ["dr/seed_0", "norml/seed_0"]
    assert [r.name for r in find_runs([exp / "dr", exp / "norml"])] == ["dr/seed_0", "norml/seed_0"]
    assert [r.name for r in find_runs([exp / "dr" / "seed_0"])] == ["seed_0"]  # a run alone: by its folder
    assert [r.name for r in find_runs([tmp_path / "linked"])] == ["norml/seed_0"]  # where it is linked

    out = exp / "figures"
    make_figures([exp], out)
    report = (out / "report.md").read_text()
    assert "| `dr/seed_0` | point-shaped | dr |" in report and "| `norml/seed_0` |" in report
    assert load(out, "learning_curves_point-shaped")["algorithms"]["norml"]["runs"] == ["norml/seed_0"]
    assert load(out, "summary")["envs"]["point-shaped"]["algorithms"]["dr"]["runs"] == ["dr/seed_0"]
    for written in out.iterdir():  # no file names a folder of this machine
        assert str(tmp_path) not in written.read_text(errors="replace"), written.name


def test_figure_data_is_read_from_json_or_gzip_compressed_json(tmp_path):
    import gzip

    from norml.figures.report import write_json

    data = {"env": "halfcheetah-motor", "algorithms": {"dr": {"pitch": [0.1, -0.2, float("nan")]}}}
    assert write_json(tmp_path, "pitch_x", data, compressed=True) == "pitch_x.json.gz"
    packed = (tmp_path / "pitch_x.json.gz").read_bytes()
    assert packed[:2] == b"\x1f\x8b" and not (tmp_path / "pitch_x.json").exists()
    expected = {"env": "halfcheetah-motor", "algorithms": {"dr": {"pitch": [0.1, -0.2, None]}}}  # nan: null
    assert read_figure_data(tmp_path, "pitch_x") == expected
    write_json(tmp_path, "pitch_x", data, compressed=True)
    assert (tmp_path / "pitch_x.json.gz").read_bytes() == packed  # no time in the header: the same bytes
    write_json(tmp_path, "pitch_x", data)  # the plain form replaces the compressed one
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pitch_x.json"]
    assert read_figure_data(tmp_path, "pitch_x") == expected
    assert read_figure_data(tmp_path, "missing") is None

    (tmp_path / "pitch_x.json.gz").write_bytes(packed)
    with pytest.raises(FiguresError, match="holds both pitch_x.json and pitch_x.json.gz"):
        read_figure_data(tmp_path, "pitch_x")
    (tmp_path / "pitch_x.json").unlink()
    (tmp_path / "pitch_x.json.gz").write_bytes(packed[:-8])  # cut short
    with pytest.raises(FiguresError, match="pitch_x.json.gz' cannot be read"):
        read_figure_data(tmp_path, "pitch_x")
    (tmp_path / "pitch_x.json.gz").write_bytes(gzip.compress(b"[1, 2]"))
    with pytest.raises(FiguresError, match="is not a JSON object"):
        read_figure_data(tmp_path, "pitch_x")


def test_the_committed_fig6b_pitch_data_is_compressed_and_reads():
    from pathlib import Path

    figures = Path(__file__).resolve().parents[2] / "results" / "fig6b" / "figures"
    assert not (figures / "pitch_halfcheetah-motor.json").exists()
    data = read_figure_data(figures, "pitch_halfcheetah-motor")
    for d in data["algorithms"].values():  # the stored summary is the stored steps'
        assert d["mean"] == pytest.approx(np.mean(d["pitch"])) and d["std"] == pytest.approx(np.std(d["pitch"]))
    assert "data: `pitch_halfcheetah-motor.json.gz`" in (figures / "report.md").read_text()
