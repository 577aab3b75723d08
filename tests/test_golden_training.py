"""The redesign keeps the results: short trainings against metrics recorded before it.

tests/data/golden_training.json was written by `tests/golden_training.py` at commit c4d2e7e,
before the env registry, the perturbation transforms and the architecture work of issue 11. On
the jax/jaxlib it records, every metric and every parameter byte must be identical; on another
version (the lowest-versions CI) XLA may round differently, so they must agree to float32
rounding amplified over three iterations.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import jaxlib
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from golden_training import CASES, run_case  # noqa: E402

GOLDEN = json.loads((Path(__file__).parent / "data" / "golden_training.json").read_text())
SAME_VERSIONS = GOLDEN["versions"] == {"jax": jax.__version__, "jaxlib": jaxlib.__version__}


@pytest.mark.parametrize("case", [f"{env}/{algo}" for env, algo in CASES])
def test_training_matches_the_recorded_run(case):
    env, algo = case.split("/")
    got, want = run_case(env, algo), GOLDEN["runs"][case]
    assert [sorted(row) for row in got["metrics"]] == [sorted(row) for row in want["metrics"]]
    if SAME_VERSIONS:
        assert got["metrics"] == want["metrics"]
        assert got["params_sha256"] == want["params_sha256"]
    else:
        for g, w in zip(got["metrics"], want["metrics"], strict=True):
            for key in w:
                np.testing.assert_allclose(g[key], w[key], rtol=1e-3, atol=1e-5, err_msg=f"{case} {key}")
        np.testing.assert_allclose(got["params_sum"], want["params_sum"], rtol=1e-3, atol=1e-5)
