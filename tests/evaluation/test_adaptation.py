"""Adaptation as a result: the cross-task matrix, its specificity, and the DR / oracle bounds.

Known answers: a trained NoRML on the shaped point task (results/fig3a) adapts to the rotation
it saw, so its matrix is strongly diagonal; DR takes no inner step, so every row of its matrix
is the same and its specificity is exactly 0.
"""

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from norml import envs
from norml.envs.single_task import SingleTaskEnv
from norml.errors import ConfigError
from norml.evaluation import (
    AdaptationError,
    adaptation_bounds,
    adaptation_summary,
    cross_task_run,
    heldout_returns,
    needs_adaptation,
    specificity,
)
from norml.learner import Hyperparams, MetaLearner
from norml.presets import resolve_config

FIG3A = Path(__file__).resolve().parents[2] / "results" / "fig3a"


def test_specificity_is_mean_diagonal_minus_mean_off_diagonal():
    m = [[1.0, -2.0, -4.0], [0.0, 3.0, -1.0], [-3.0, 1.0, 2.0]]
    assert specificity(m) == pytest.approx(2.0 - (-9.0 / 6.0))
    assert specificity(np.ones((4, 4)) * 7.0) == 0.0  # identical rows: nothing task-specific
    # identical rows of unequal columns: exactly 0 too, whatever order the sums take
    rows = np.tile([[194.5, 0.1, -3.3e-4, 87.123456789]], (4, 1))
    assert specificity(rows) == 0.0
    assert math.isnan(specificity([[5.0]]))
    with pytest.raises(ValueError, match="square"):
        specificity([[1.0, 2.0]])


@pytest.mark.slow
def test_a_trained_norml_adapts_to_the_task_it_saw_and_dr_does_not():
    norml = cross_task_run(FIG3A / "norml" / "seed_0", deterministic=True)
    matrix = np.asarray(norml["matrix"])
    assert matrix.shape == (20, 20) and norml["post"] == list(np.diag(matrix))
    # adapted on rotation i it reaches the goal on rotation i and misses it on most others
    assert norml["specificity"] > 10.0
    assert norml["post_return"] > -1.0 > -9.0 > norml["pre_return"]
    assert norml["post_minus_offset"] > 5.0  # the offset alone does not get there
    assert norml["standing_return"] == pytest.approx(-10.0)  # the zero action stays at the start

    dr = cross_task_run(FIG3A / "dr" / "seed_0", num_tasks=6, adapt_rollouts=5, score_episodes=5)
    rows = np.asarray(dr["matrix"])
    assert dr["specificity"] == 0.0 and (rows == rows[0]).all()
    assert dr["offset"] is None and dr["post_minus_offset"] is None
    # heldout_returns scores with the same key: DR's bound equals its cross-task rows
    bound = heldout_returns(FIG3A / "dr" / "seed_0", 6, 5)
    np.testing.assert_allclose(bound["returns"], rows[0], rtol=1e-5)
    assert (bound["single_task"], bound["algo"]) == (-1, "dr")


def _report(post, offset, standing, n=2):
    return {
        "env": "e",
        "heldout_tasks": n,
        "post_return": post,
        "offset_return": offset,
        "standing": [standing] * n,
        "standing_return": standing,
        "specificity": 1.0,
        "post_minus_offset": None if offset is None else post - offset,
        "pre_return": 0.0,
        "run_seed": 0,
    }


def _bound(returns, algo="dr", single_task=-1, eval_tasks=2, env="e"):
    return {
        "run_dir": f"{algo}{single_task}",
        "env": env,
        "algo": algo,
        "single_task": single_task,
        "eval_tasks": eval_tasks,
        "returns": returns,
    }


def test_bounds_place_post_between_dr_and_the_oracles():
    dr = [_bound([100.0, 60.0]), _bound([80.0, 40.0])]  # averaged: [90, 50], mean 70
    oracles = [_bound([300.0, 0.0], single_task=0), _bound([0.0, 210.0], single_task=1)]  # their own tasks: 255
    bounds = adaptation_bounds(_report(post=160.0, offset=90.0, standing=20.0), dr, oracles)
    assert bounds["dr"] == [90.0, 50.0] and bounds["oracle"] == [300.0, 210.0]
    assert bounds["gap_closed"] == pytest.approx((160.0 - 70.0) / (255.0 - 70.0))
    assert bounds["offset_gap_closed"] == pytest.approx((90.0 - 70.0) / (255.0 - 70.0))
    assert bounds["dr_share"] == pytest.approx((70.0 - 20.0) / (255.0 - 20.0))
    assert bounds["needs_adaptation"]  # 21 % < 60 %
    assert not needs_adaptation(dr=200.0, oracle=255.0, standing=20.0)


@pytest.mark.parametrize(
    "dr, oracles, message",
    [
        ([], [_bound([1.0, 1.0], single_task=0), _bound([1.0, 1.0], single_task=1)], "at least one DR"),
        ([_bound([1.0, 1.0])], [_bound([1.0, 1.0], single_task=0)], "no oracle for held-out task 1"),
        ([_bound([1.0, 1.0])], [_bound([1.0, 1.0], single_task=j, eval_tasks=4) for j in (0, 1)], "task 0 of 2"),
        ([_bound([1.0, 1.0], env="other")], [], "not of 'e'"),
        ([_bound([1.0, 1.0], algo="norml")], [], "not a DR run"),
        ([_bound([1.0, 1.0, 1.0])], [], "scored on 3 tasks"),
    ],
)
def test_bounds_that_do_not_fit_are_refused(dr, oracles, message):
    with pytest.raises(AdaptationError, match=message):
        adaptation_bounds(_report(1.0, None, 0.0), dr, oracles)


def test_the_summary_over_seeds_gives_iqms_and_bootstrap_intervals():
    reports = [{**_report(float(p), float(p) - 1.0, 0.0), "run_seed": s} for s, p in enumerate((1, 2, 3, 4, 5))]
    summary = adaptation_summary(
        reports, [{"gap_closed": g, "offset_gap_closed": 0.0} for g in (0.1, 0.2, 0.3, 0.4, 0.5)]
    )
    assert summary["seeds"] == [0, 1, 2, 3, 4]
    assert summary["post_minus_offset"]["iqm"] == pytest.approx(1.0)
    assert summary["post_minus_offset"]["ci95"] == pytest.approx([1.0, 1.0])
    low, high = summary["gap_closed"]["ci95"]
    assert summary["gap_closed"]["iqm"] == pytest.approx(0.3)
    assert low <= 0.3 <= high and low < high
    with pytest.raises(AdaptationError, match="2 bounds for 5"):
        adaptation_summary(reports, [{"gap_closed": 0.0, "offset_gap_closed": 0.0}] * 2)


# ---------------------------------------------------------------------------- oracles
def test_a_single_task_env_trains_and_evaluates_on_one_held_out_task():
    family = envs.make("point-shaped")
    oracle = SingleTaskEnv(family, 3, 20)
    expected = family.heldout_tasks(20).rotation[3]
    assert (oracle.sample_tasks(jax.random.key(0), 5).rotation == expected).all()
    assert (oracle.heldout_tasks(2).rotation == expected).all()
    with pytest.raises(ValueError, match="not one of the 20"):
        SingleTaskEnv(family, 20, 20)


def test_single_task_reaches_the_learner_and_is_range_checked():
    config = resolve_config("point-shaped", "dr", overrides={"single_task": 1, "eval_tasks": 4})
    learner = MetaLearner.from_config(config)
    assert isinstance(learner.env, SingleTaskEnv) and (learner.env.index, learner.env.count) == (1, 4)
    with pytest.raises(ConfigError, match="single_task must be -1"):
        resolve_config("point-shaped", "dr", overrides={"single_task": 4, "eval_tasks": 4})


# ---------------------------------------------------------------------------- reversed actuators
def test_actuator_signs_balance_training_tasks_and_list_held_out_ones_in_order():
    from norml.envs.perturbations import ActuatorSigns

    signs = ActuatorSigns(((1.0, 1.0), (-1.0, 1.0), (1.0, -1.0)))
    drawn = np.asarray(signs.sample(jax.random.key(3), 7).signs)
    counts = [int((drawn == np.asarray(p)).all(axis=1).sum()) for p in signs.patterns]
    assert sorted(counts) == [2, 2, 3]  # 7 = 2 x 3 + one drawn at random
    held = np.asarray(signs.heldout(jax.random.key(0), 4).signs)
    np.testing.assert_array_equal(held, [[1, 1], [-1, 1], [1, -1], [1, 1]])
    np.testing.assert_array_equal(
        signs.action(jnp.array([0.5, -0.25]), signs.heldout(None, 2)._replace(signs=jnp.array([-1.0, 1.0]))),
        [-0.5, -0.25],
    )
    with pytest.raises(ValueError, match="one length"):
        ActuatorSigns(((1.0,), (1.0, -1.0)))
    with pytest.raises(ValueError, match=r"\+1 or -1"):
        ActuatorSigns(((0.5, 1.0),))


@pytest.mark.parametrize("family", ["hopper-reverse", "halfcheetah-reverse"])
def test_a_reversed_robot_under_action_a_moves_as_the_normal_one_under_minus_a(family):
    env = envs.make(family, sim_backend="mujoco-batch")
    tasks = env.heldout_tasks(2)  # normal, reversed
    normal, reversed_ = (jax.tree_util.tree_map(lambda x, i=i: x[i], tasks) for i in range(2))
    assert (reversed_.signs == -1).all() and (normal.signs == 1).all()
    action = jnp.linspace(-0.9, 0.8, env.action_size)
    state, _ = env.reset(jax.random.key(0), normal)
    a = env.step(state, action, reversed_)
    b = env.step(state, -action, normal)
    np.testing.assert_array_equal(a.observation, b.observation)


# ---------------------------------------------------------------------------- command line and figure
TINY = dict(
    seed=0,
    iterations=4,
    num_tasks=2,
    rollouts_per_task=3,
    eval_every=0,
    eval_tasks=2,
    checkpoint_every=0,
    policy_hidden=(8,),
    advantage_hidden=(8,),
    tensorboard=False,
)


def _untrained_run(path, config):
    """A run directory holding the initial state as its checkpoint: what evaluation reads, without
    compiling a training."""
    from norml import run_dir
    from norml.training import checkpoint

    path.mkdir(parents=True)
    run_dir.write_config(path, config)
    run_dir.start_metrics(path)
    state = MetaLearner.from_config(config).init(jax.random.key(config.seed), Hyperparams.from_config(config))
    run_dir.write_checkpoint(path, int(state.iteration), checkpoint.encode_checkpoint(state, config))


@pytest.fixture(scope="module")
def experiment(tmp_path_factory, small_config):
    """An experiment's layout on the point task: norml, dr and the oracles of both held-out tasks."""
    root = tmp_path_factory.mktemp("experiment")
    _untrained_run(root / "norml" / "seed_0", small_config(TINY, algo="norml"))
    _untrained_run(root / "dr" / "seed_0", small_config(TINY, algo="dr"))
    for task in (0, 1):  # seeds of their own: an oracle equal to DR would leave no gap to close
        seed = 1 + task
        _untrained_run(
            root / f"oracle-{task}" / f"seed_{seed}", small_config(TINY, algo="dr", single_task=task, seed=seed)
        )
    return root


@pytest.mark.slow
def test_norml_eval_gives_the_matrix_and_the_bounds(experiment, tmp_path, capsys):
    from norml.cli import main

    out = tmp_path / "eval.json"
    args = ["eval", str(experiment / "norml" / "seed_0"), "--rollouts", "3", "--cross-task"]
    assert main([*args, "--bounds", str(experiment), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "specificity (mean diagonal - mean off-diagonal)" in text and "of the DR-to-oracle gap" in text
    report = json.loads(out.read_text())["cross_task"]
    bounds = report["bounds"]
    oracle = [heldout_returns(experiment / f"oracle-{j}" / f"seed_{1 + j}", 2, 3)["returns"][j] for j in (0, 1)]
    assert bounds["oracle_return"] != bounds["dr_return"]
    assert bounds["oracle"] == pytest.approx(oracle)
    gap = (report["post_return"] - bounds["dr_return"]) / (bounds["oracle_return"] - bounds["dr_return"])
    assert bounds["gap_closed"] == pytest.approx(gap)
    assert main([*args[:-1], "--bounds", str(experiment)]) == 2  # --bounds without --cross-task
    assert "--bounds needs --cross-task" in capsys.readouterr().err


@pytest.mark.slow
def test_the_adaptation_figure_reports_the_bounds(experiment, tmp_path):
    from norml.figures import find_runs, make_figures
    from norml.figures.runs import by_env

    result = make_figures([experiment], tmp_path / "figures", rollout_counts=(1,))
    assert "adaptation_point-shaped" in result["figures"]
    data = json.loads((tmp_path / "figures" / "adaptation_point-shaped.json").read_text())
    norml = data["algorithms"]["norml"]
    assert norml["bounds"] is not None and norml["summary"]["seeds"] == [0]
    assert data["oracle_runs"] == ["oracle-0 seed 1", "oracle-1 seed 2"]
    assert "gap closed" in (tmp_path / "figures" / "report.md").read_text()
    assert len(norml["dr_returns"]) == 1  # the oracles are groups of their own, not DR's seeds
    groups = by_env(find_runs([experiment]))["point-shaped"]
    assert {name: len(runs) for name, runs in groups.items()} == {"norml": 1, "dr": 1, "oracle-0": 1, "oracle-1": 1}
