"""`norml claims`: each paper claim's verdict follows from the results by the stated rules."""

import gzip
import json
from pathlib import Path

import pytest

from norml.cli import main
from norml_paper.claims import BEGIN, END, FAILS, HOLDS, NOT_RUN, claims_table, markdown, write_readme_section

ROOT = Path(__file__).resolve().parents[2]
CLAIMS_PAGE = ROOT / "docs" / "reproduction" / "claims.md"  # where `norml claims results/ --readme ...` writes


def write_run(root, experiment, algo, seed, env, evals, every=50, fields=None):
    """A run directory with held-out evaluations `evals` at iterations every, 2 every, ...; its
    folder is named `algo`, and `fields` (a dict) override its config's."""
    run = root / experiment / algo / f"seed_{seed}"
    run.mkdir(parents=True)
    config = {"env": env, "algo": algo, "seed": seed, "eval_every": every, "iterations": every * len(evals)}
    config.update(fields or {})
    if config["algo"] == "dr":
        config.update(inner_lr_init=0.0, inner_lr_type="fixed")
    (run / "config.json").write_text(json.dumps({"config": config}))
    rows = [{"iteration": every * (i + 1), "post_return": v, "eval_post_return": v} for i, v in enumerate(evals)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def verdicts(root):
    return {v.claim: v for v in claims_table(root)}


def test_cartpole_claims_follow_the_decision_rules(tmp_path):
    env = "cartpole-sensor"
    for seed in range(5):
        write_run(tmp_path, "fig5b", "norml", seed, env, [300, 500, 500, 500])  # solved at iteration 100
        write_run(tmp_path, "fig5b", "maml", seed, env, [100, 200, 400, 500])  # solved at 200
        write_run(tmp_path, "fig5b", "maml-offset", seed, env, [100, 100, 300, 500])
        write_run(tmp_path, "fig5b", "maml-laf", seed, env, [100, 200, 300, 500])  # does reach 500
        write_run(tmp_path, "fig5b", "dr", seed, env, [40, 41, 42, 43 + seed])
    v = verdicts(tmp_path)
    assert v["DR cannot solve cartpole (presets)"].status == HOLDS
    assert "solved 0/5" in v["DR cannot solve cartpole (presets)"].result
    assert v["NoRML and MAML both reach 500 (presets)"].status == HOLDS
    faster = v["NoRML converges faster than MAML (presets)"]
    assert faster.status == HOLDS and "IQM 100 vs 200" in faster.result
    assert v["Without the offset NoRML does not reach a high return (presets)"].status == FAILS
    assert v["Without the learned advantage convergence is slower (presets)"].status == HOLDS
    # nothing of the other settings was run
    assert v["DR cannot solve cartpole (reference observation)"].status == NOT_RUN
    assert v["NoRML beats MAML in speed and final return on the half cheetah"].status == NOT_RUN


def test_a_reversed_outcome_does_not_hold_and_overlap_is_inconclusive(tmp_path):
    env = "point-sparse"
    for seed in range(6):
        write_run(tmp_path, "fig3c", "norml", seed, env, [-90, -50 - seed])  # never >= -2
        write_run(tmp_path, "fig3c", "maml", seed, env, [-90, -1.5])
    v = verdicts(tmp_path)
    assert v["NoRML adapts on the sparse point task"].status == FAILS
    assert v["MAML degrades dramatically with sparse rewards: NoRML ends above it"].status == FAILS
    # overlapping outcomes: no decision either way
    for seed in range(6, 12):
        write_run(tmp_path / "b", "fig3c", "norml", seed, env, [-90, -1.0 if seed % 2 else -80.0])
        write_run(tmp_path / "b", "fig3c", "maml", seed, env, [-90, -1.0 if seed % 3 else -80.0])
    assert (
        verdicts(tmp_path / "b")["MAML degrades dramatically with sparse rewards: NoRML ends above it"].status
        == "inconclusive"
    )


FRESH = "NoRML is reliable on the sparse point task: 9 of 10 fresh seeds at >= -2.5, none below -5"


@pytest.mark.parametrize(
    ("finals", "status"),
    [
        ([-1.8] * 9 + [-2.51], HOLDS),  # one seed may miss the bar
        ([-1.8] * 8 + [-2.51, -2.6], FAILS),  # two may not
        ([-1.8] * 9 + [-5.2], FAILS),  # and none may collapse
        ([-1.8] * 9, "inconclusive"),  # too few seeds to decide
    ],
)
def test_the_fresh_seed_reliability_claim_follows_its_rule(tmp_path, finals, status):
    for seed, value in enumerate(finals):
        write_run(tmp_path, "point-sparse-fresh", "norml", 200 + seed, "point-sparse", [-90, value])
    v = verdicts(tmp_path)[FRESH]
    assert v.status == status
    if status != "inconclusive":
        assert f"{sum(x >= -2.5 for x in finals)} at >= -2.5" in v.result
    assert verdicts(tmp_path / "none")[FRESH].status == NOT_RUN


CARTPOLE = "NoRML adapts on the velocity-less cartpole with Meta-SGD from alpha 0.1: 4 of 5 seeds at >= 450"


@pytest.mark.parametrize(
    ("finals", "status"),
    [
        ([460, 470, 455, 480, 300], HOLDS),  # one seed may miss 450
        ([460, 470, 449, 480, 300], FAILS),  # two may not
        ([460, 470, 455, 480], "inconclusive"),  # too few seeds to decide
    ],
)
def test_the_cartpole_target_follows_its_rule(tmp_path, finals, status):
    for seed, value in enumerate(finals):
        write_run(tmp_path, "cartpole-reference-alpha", "norml", seed, "cartpole-sensor", [45, value])
    v = verdicts(tmp_path)[CARTPOLE]
    assert v.status == status
    if status != "inconclusive":
        assert f"{sum(x >= 450 for x in finals)} at >= 450" in v.result and "below" not in v.result


CEILING = "On the velocity-less cartpole a policy trained with rewards on one task (an oracle) ends at >= 450"


@pytest.mark.parametrize(
    ("small", "preset", "status"),
    [
        ([460, 470, 455, 480, 300, 465], [200] * 6, HOLDS),  # the better configuration decides
        ([300] * 6, [460, 470, 455, 480, 300, 465], HOLDS),
        ([440, 445, 300, 480, 300, 449], [200] * 6, FAILS),
        ([460, 470, 455, 480, 300], [200] * 6, "inconclusive"),  # one run short
    ],
)
def test_the_cartpole_ceiling_follows_its_rule(tmp_path, small, preset, status):
    for configuration, finals in (("small", small), ("preset", preset)):
        for n, value in enumerate(finals):
            task, seed = n % 2, n // 2
            folder = f"{configuration}-{task}"
            write_run(
                tmp_path,
                "cartpole-reference-ceiling",
                folder,
                seed,
                "cartpole-sensor",
                [45, value],
                fields={"algo": "dr", "single_task": task},
            )
    v = verdicts(tmp_path)[CEILING]
    assert v.status == status
    assert "small: IQM" in v.result and "preset: IQM" in v.result
    assert verdicts(tmp_path / "none")[CEILING].status == NOT_RUN


def test_unfinished_runs_do_not_count(tmp_path):
    env = "point-sparse"
    for seed in range(3):
        write_run(tmp_path, "fig3c", "norml", seed, env, [-90, -1.5])
        write_run(tmp_path, "fig3c", "maml", seed, env, [-90, -80])
    unfinished = tmp_path / "fig3c" / "norml" / "seed_9"
    write_run(tmp_path, "fig3c", "norml", 9, env, [-90, -95])
    config = json.loads((unfinished / "config.json").read_text())
    config["config"]["iterations"] = 1000  # it stopped at iteration 100 of 1000
    (unfinished / "config.json").write_text(json.dumps(config))
    v = verdicts(tmp_path)["NoRML adapts on the sparse point task"]
    assert v.status == HOLDS and "3 seeds" in v.result and "solved 3/3" in v.result


def test_readme_section_is_replaced_between_the_markers_only(tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\nbefore\n{BEGIN}\nold table\n{END}\nafter\n")
    write_run(tmp_path / "results", "fig3c", "norml", 0, "point-sparse", [-1.0])
    assert main(["claims", str(tmp_path / "results"), "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("# title\n\nbefore\n") and text.endswith(f"{END}\nafter\n")
    assert "old table" not in text and "| claim |" in text
    readme.write_text("no markers here\n")
    assert main(["claims", str(tmp_path / "results"), "--readme", str(readme)]) == 2
    assert "no claims markers" in capsys.readouterr().err
    assert readme.read_text() == "no markers here\n"  # untouched
    try:
        write_readme_section(tmp_path / "missing.md", [])
    except OSError:
        pass
    else:
        raise AssertionError("a missing README must raise")


def test_an_unreadable_results_folder_is_an_error_not_a_missing_experiment(tmp_path, capsys):
    run = tmp_path / "fig3c" / "norml" / "seed_0"
    run.mkdir(parents=True)
    (run / "config.json").write_text("{not json")
    assert main(["claims", str(tmp_path)]) == 2
    assert "config.json is not valid JSON" in capsys.readouterr().err
    assert main(["claims", str(tmp_path / "nowhere")]) == 2


def test_a_folder_holding_only_its_plan_is_not_run_yet(tmp_path):
    (tmp_path / "point-sparse-fresh").mkdir()
    (tmp_path / "point-sparse-fresh" / "PLAN.md").write_text("fixed before the runs")
    assert verdicts(tmp_path)[FRESH].status == NOT_RUN


def test_cheetah_claims_read_the_runs_and_the_figure_data(tmp_path):
    env = "halfcheetah-motor"
    write_run(tmp_path, "fig7", "norml", 0, env, [500, 1500, 2000])
    write_run(tmp_path, "fig7", "maml", 0, env, [50, 60, 70])
    figures = tmp_path / "fig7" / "figures"
    figures.mkdir()
    counts = [1, 2, 5, 10, 25, 50]
    rollouts = {
        "rollout_counts": counts,
        "algorithms": {
            "norml": {"post_mean": [1950, 1990, 1960, 1980, 1950, 2000]},  # K = 1 within 90 % of the best
            "maml": {"post_mean": [20, 30, 90, 100, 95, 98]},  # needs K = 5
        },
    }
    (figures / "rollout_counts_halfcheetah-motor.json").write_text(json.dumps(rollouts))
    (tmp_path / "fig6b" / "figures").mkdir(parents=True)
    pitch = {
        "algorithms": {
            "norml": {"std": 0.10, "mean_return": 2000, "iteration": 1000, "seed": 0},
            "dr": {"std": 0.13, "mean_return": 1900, "iteration": 1000, "seed": 0},
        }
    }
    (tmp_path / "fig6b" / "figures" / "pitch_halfcheetah-motor.json").write_text(json.dumps(pitch))
    v = verdicts(tmp_path)
    speed = v["NoRML beats MAML in speed and final return on the half cheetah"]
    assert speed.status == HOLDS and "1 vs 1 seed(s): final 2000 vs 70" in speed.result
    assert v["NoRML adapts from one rollout, MAML needs five or more"].status == HOLDS
    assert v["DR's cheetah gait pitches more than fine-tuned NoRML's"].status == HOLDS
    pitch["algorithms"]["dr"]["mean_return"] = 1700  # wider, but not a similar return
    (tmp_path / "fig6b" / "figures" / "pitch_halfcheetah-motor.json").unlink()
    packed = gzip.compress(json.dumps(pitch).encode())  # as norml figures writes the per-step data
    (tmp_path / "fig6b" / "figures" / "pitch_halfcheetah-motor.json.gz").write_bytes(packed)
    wide = verdicts(tmp_path)["DR's cheetah gait pitches more than fine-tuned NoRML's"]
    assert wide.status == FAILS and "not within 10 %" in wide.result
    rollouts["algorithms"]["maml"]["post_mean"] = [95, 96, 97, 98, 99, 100]  # MAML adapts from one rollout too
    (figures / "rollout_counts_halfcheetah-motor.json").write_text(json.dumps(rollouts))
    assert verdicts(tmp_path)["NoRML adapts from one rollout, MAML needs five or more"].status == FAILS


def test_adaptation_claims_follow_the_decision_rules(tmp_path):
    from norml.evaluation import adaptation_bounds, adaptation_summary
    from norml_paper.claims.measure import INCONCLUSIVE

    family = "hopper-reverse"

    def write(posts, offsets, specificities, dr=100.0, oracle=300.0, standing=50.0, folder=family):
        reports = [
            {
                "env": family,
                "heldout_tasks": 2,
                "run_seed": s,
                "pre_return": 0.0,
                "post_return": p,
                "offset_return": o,
                "post_minus_offset": p - o,
                "specificity": sp,
                "standing": [standing] * 2,
                "standing_return": standing,
            }
            for s, (p, o, sp) in enumerate(zip(posts, offsets, specificities, strict=True))
        ]
        bound = {"run_dir": "x", "env": family, "eval_tasks": 2, "returns": [dr, dr], "algo": "dr", "single_task": -1}
        oracles = [{**bound, "algo": "dr", "single_task": j, "returns": [oracle, oracle]} for j in (0, 1)]
        bounds = [adaptation_bounds(r, [bound], oracles) for r in reports]
        data = {"algorithms": {"norml": {"bounds": bounds, "summary": adaptation_summary(reports, bounds)}}}
        figures = tmp_path / folder / "figures"
        figures.mkdir(parents=True, exist_ok=True)
        (figures / f"adaptation_{family}.json").write_text(json.dumps(data))
        return verdicts(tmp_path)

    assert verdicts(tmp_path)[f"One robust policy cannot do the {family} tasks"].status == NOT_RUN
    v = write(posts=[260, 250, 270, 240, 280], offsets=[150] * 5, specificities=[60, 70, 80, 65, 75])
    assert v[f"One robust policy cannot do the {family} tasks"].status == HOLDS  # (100-50)/(300-50) = 20 %
    assert v[f"NoRML's reward-free adaptation is task-specific on {family}"].status == HOLDS
    assert v[f"NoRML's inner step adds to the offset on {family}"].status == HOLDS
    assert v[f"NoRML closes half the DR-to-oracle gap on {family}"].status == HOLDS  # IQM 0.8
    v = write(posts=[110, 90, 130, 100, 120], offsets=[110, 95, 125, 101, 119], specificities=[5, -5, 2, -3, 1], dr=250)
    assert v[f"One robust policy cannot do the {family} tasks"].status == FAILS  # 80 %
    assert v[f"NoRML's reward-free adaptation is task-specific on {family}"].status == INCONCLUSIVE
    closes = v[f"NoRML closes half the DR-to-oracle gap on {family}"]
    assert closes.status == FAILS and "gap closed IQM -2.80" in closes.result  # (110 - 250) / 50, ...
    # another folder of the same family: its own rows, named by what it changes
    later = f"NoRML closes half the DR-to-oracle gap on {family} (300 iterations)"
    assert v[later].status == NOT_RUN
    v = write(posts=[260, 250, 270, 240, 280], offsets=[150] * 5, specificities=[60] * 5, folder="hopper-reverse-300")
    assert v[later].status == HOLDS and v[f"NoRML closes half the DR-to-oracle gap on {family}"].status == FAILS


def test_the_docs_page_holds_the_claims_markers_and_names_itself_in_them():
    text = CLAIMS_PAGE.read_text()
    assert BEGIN in text and END in text
    assert "docs/reproduction/claims.md" in BEGIN  # the marker says how to regenerate the table


@pytest.mark.slow
def test_the_docs_claims_table_is_what_norml_claims_writes_from_results(tmp_path):
    page = tmp_path / "claims.md"
    page.write_text(CLAIMS_PAGE.read_text())
    write_readme_section(page, markdown(claims_table(ROOT / "results")))
    assert page.read_text() == CLAIMS_PAGE.read_text(), (
        "docs/reproduction/claims.md is stale: norml claims results/ --readme docs/reproduction/claims.md"
    )
