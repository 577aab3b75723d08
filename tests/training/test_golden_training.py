"""The redesign keeps the results: short trainings against metrics recorded before it.

tests/training/data/golden_training.json was first written by `tests/training/golden_training.py` at
commit c4d2e7e, before the env registry, the perturbation transforms and the architecture work
of issue 11, and every commit since reproduced it bit for bit on the machine kind it was
recorded on. On 2026-12-17 another machine ("x86_64: avx avx2 f16c fma sse4_1 sse4_2 sse4a",
an AMD EPYC) reproduced it only to rounding: XLA's CPU code uses the host's SIMD extensions,
so vector widths and fused multiply-adds, and with them the rounding of reductions, differ.
There the code before and after hyperparameters became traced inputs gave the identical record
(every metric and parameter byte), which agrees with c4d2e7e's within the tolerances below, and
that record replaced the first one, now with the CPU's features in it. With the jax/jaxlib and
the CPU features it records, every metric and every parameter byte must be identical.

On other versions (the lowest-versions CI: jax 0.8.0, optax 0.2.5) or other CPUs XLA rounds
differently, and the differences grow: Adam's step is lr * m / sqrt(v) whatever a gradient component's size, so
a component that rounding flips near zero moves its parameter by a whole step. Parameters then
differ by up to ~lr per step, and three iterations of 20-60-step rollouts carry that into the
returns. The cross-version check is therefore on what training is for, with tolerances about
2.5x the largest differences measured on that stack (2026-12-17): returns within 2%, gradient
norms within 0.2% on the first iteration (identical parameters, rounding only) and 5% after,
PPO losses (~0 at ratio 1) within 1e-4. An API whose meaning changed between versions (an
optimizer's defaults, a PRNG) moves these by far more.

The trainings run in a subprocess at norml's own XLA optimization level: the rest of the test
session compiles at -O0 (tests/conftest.py), whose rounding differs.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jax
import jaxlib
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from golden_training import CASES, cpu_features  # noqa: E402

GOLDEN = json.loads((Path(__file__).parent / "data" / "golden_training.json").read_text())
SAME_VERSIONS = GOLDEN["versions"] == {"jax": jax.__version__, "jaxlib": jaxlib.__version__}
SAME_MACHINE = SAME_VERSIONS and GOLDEN.get("cpu") == cpu_features()


@pytest.fixture(scope="module")
def golden_runs(tmp_path_factory, production_environment) -> dict:
    out = tmp_path_factory.mktemp("golden") / "golden_training.json"
    script = Path(__file__).with_name("golden_training.py")
    done = subprocess.run(
        [sys.executable, str(script), str(out)], env=production_environment, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(out.read_text())["runs"]


@pytest.mark.slow
@pytest.mark.xdist_group("golden-training")  # one worker runs the module's one subprocess
@pytest.mark.parametrize("case", [f"{env}/{algo}" for env, algo in CASES])
def test_training_matches_the_recorded_run(golden_runs, case):
    got, want = golden_runs[case], GOLDEN["runs"][case]
    assert [sorted(row) for row in got["metrics"]] == [sorted(row) for row in want["metrics"]]
    if SAME_MACHINE:
        assert got["metrics"] == want["metrics"]
        assert got["params_sha256"] == want["params_sha256"]
    else:
        for i, (g, w) in enumerate(zip(got["metrics"], want["metrics"], strict=True)):
            assert g["iteration"] == w["iteration"] and g["env_steps"] == w["env_steps"]
            for key in ("pre_return", "post_return", "eval_pre_return", "eval_post_return"):
                if key in w:
                    np.testing.assert_allclose(g[key], w[key], rtol=2e-2, err_msg=f"{case} {key} iteration {i + 1}")
            np.testing.assert_allclose(g["grad_norm"], w["grad_norm"], rtol=2e-3 if i == 0 else 5e-2, err_msg=case)
            np.testing.assert_allclose(g["outer_loss"], w["outer_loss"], atol=1e-4, err_msg=case)
