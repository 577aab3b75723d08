"""norml.train, the Python entry point: its progress reports."""

import pytest

import norml
from norml.config import ConfigError

TINY = dict(num_tasks=2, rollouts_per_task=2, eval_every=0, checkpoint_every=0, iterations=3, iterations_per_call=2)


@pytest.mark.slow
def test_progress_is_called_after_every_chunk_with_increasing_iterations():
    calls = []
    result = norml.train("point-shaped", "norml", progress=lambda *a: calls.append(a), **TINY)
    assert [(i, total) for i, total, _ in calls] == [(2, 3), (3, 3)]  # chunks of 2, then the last 1
    assert all(metrics["iteration"] == i and "pre_return" in metrics for i, _, metrics in calls)
    assert calls[-1][2] == result.metrics[-1]


@pytest.mark.slow
def test_progress_over_seeds_averages_their_latest_rows(capsys):
    calls, chunks = [], []
    results = norml.train(
        "point-shaped", "norml", seeds=[0, 1], progress=lambda *a: calls.append(a), callback=chunks.append, **TINY
    )
    assert [i for i, _, _ in calls] == [2, 3] and len(chunks) == 2  # the callback still gets every chunk
    mean = sum(r.metrics[-1]["pre_return"] for r in results) / 2
    assert calls[-1][2]["pre_return"] == pytest.approx(mean)
    assert capsys.readouterr().err == ""  # a callable replaces the bar


@pytest.mark.slow
def test_progress_true_draws_a_text_bar_on_stderr(capsys):
    norml.train("point-shaped", "maml", progress=True, **TINY)
    captured = capsys.readouterr()
    assert "point-shaped maml" in captured.err and "3/3" in captured.err and captured.out == ""


def test_a_bad_progress_is_a_clear_error():
    with pytest.raises(ConfigError, match="progress must be True, False, None or a callable, got int"):
        norml.train("point-shaped", "norml", progress=5, **TINY)
