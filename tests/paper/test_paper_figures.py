"""norml_paper.figures: the paper's report headings and solve thresholds, on synthetic runs."""

from types import SimpleNamespace

import pytest

from norml.cli import main
from norml.figures import SPECS
from norml.figures.summary import NO_THRESHOLD, report_lines, summarize
from norml_paper.figures import FIGURE_TITLES, PAPER_SPECS, SOLVE_THRESHOLDS


def _run(name, seed, final):
    """What the summary reads of a run: its seed, name and metrics rows (the last with a held-out return)."""
    rows = [{"iteration": 1, "eval_post_return": final - 1.0}, {"iteration": 2, "eval_post_return": final}]
    return SimpleNamespace(name=name, seed=seed, metrics=rows)


def test_the_paper_specs_are_normls_with_the_papers_headings():
    assert [s.name for s in PAPER_SPECS] == [s.name for s in SPECS]
    for paper, library in zip(PAPER_SPECS, SPECS, strict=True):
        assert (paper.select, paper.compute, paper.draw, paper.report) == (
            library.select,
            library.compute,
            library.draw,
            library.report,
        )
        assert paper.title == FIGURE_TITLES.get(library.name, library.title)
    assert set(FIGURE_TITLES) <= {s.name for s in SPECS}
    assert PAPER_SPECS[0].title == "Learning curves (Figs. 3a, 3c, 5b, 6a)" and SPECS[0].title == "Learning curves"


def test_solve_thresholds_give_solved_seeds_and_solve_fractions():
    finals = {"point-shaped": [-0.5, -1.0, -1.5], "halfcheetah-motor": [100.0, 200.0]}
    by_env = {
        env: {"norml": [_run(f"norml/seed_{s}", s, v) for s, v in enumerate(values)]} for env, values in finals.items()
    }
    summary = summarize(by_env, SOLVE_THRESHOLDS)
    point = summary["envs"]["point-shaped"]
    assert point["solve_threshold"] == -1.0 and point["threshold_source"] == SOLVE_THRESHOLDS["point-shaped"][1]
    norml = point["algorithms"]["norml"]
    assert norml["solved"] == [True, True, False] and norml["solve_fraction"] == pytest.approx(2 / 3)
    cheetah = summary["envs"]["halfcheetah-motor"]  # no threshold: the keys, without a fraction
    assert (cheetah["solve_threshold"], cheetah["threshold_source"]) == (None, NO_THRESHOLD)
    assert cheetah["algorithms"]["norml"]["solve_fraction"] is None
    report = "\n".join(report_lines(summary, {"norml": "NoRML"}))
    assert f"Solved: final return >= -1.0 ({SOLVE_THRESHOLDS['point-shaped'][1]})." in report
    assert f"No solve threshold ({NO_THRESHOLD})." in report
    assert "| NoRML | 2 | 2 | -1.500 | no |" in report and "| solve fraction |" in report
    assert "| NoRML | 3 | -1.000 | -1.000 | [" in report and "| 0.67 |" in report

    plain = summarize(by_env)  # the library's default: no solve rule at all
    assert "solve_threshold" not in plain["envs"]["point-shaped"]
    assert "solve_fraction" not in plain["envs"]["point-shaped"]["algorithms"]["norml"]
    plain_report = "\n".join(report_lines(plain, {"norml": "NoRML"}))
    assert "solve" not in plain_report.lower() and "| NoRML | 2 | 2 | -1.500 |\n" in plain_report


def test_paper_figures_is_norml_figures_with_the_papers_rules(monkeypatch, tmp_path, capsys):
    calls = []

    def draw(paths, out, rollout_counts, seed, log):
        calls.append((paths, out, rollout_counts, seed))
        return {"out": out, "runs": 1, "figures": {"learning_curves_x": ["a.png"]}, "skipped": []}

    monkeypatch.setattr("norml_paper.figures.make_paper_figures", draw)
    argv = ["paper-figures", "runs", "--out", str(tmp_path), "--rollout-counts", "1,2", "--seed", "3"]
    assert main(argv) == 0
    assert calls == [(["runs"], str(tmp_path), (1, 2), 3)]
    assert "1 run(s): wrote 1 figure(s)" in capsys.readouterr().out
