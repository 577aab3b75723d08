import atexit
import os
import shutil
import tempfile

import pytest

from norml import compilation_cache  # imports no JAX

_SESSION_CACHE_OWNER = "NORML_TEST_SESSION_CACHE"

# Tests run on the CPU with XLA's default single-device setup, whatever the machine has.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# They compile into a persistent cache of this test session's own, never the user's: a program
# that many `norml` subprocesses (or many xdist workers) build compiles once and loads after;
# within one process, training keeps its programs across tests (see fresh_programs). JAX reads
# JAX_COMPILATION_CACHE_DIR in this process and every subprocess, the `norml` command
# NORML_CACHE_DIR. NORML_COMPILATION_CACHE=off compiles everything afresh.
# Under pytest-xdist (`-n auto`) the controller makes the directory and its workers, which inherit
# its environment, share it.
os.environ.setdefault(compilation_cache.SWITCH, "on")
if _SESSION_CACHE_OWNER not in os.environ:
    os.environ[_SESSION_CACHE_OWNER] = tempfile.mkdtemp(prefix="norml-tests-jax-cache-")
    atexit.register(shutil.rmtree, os.environ[_SESSION_CACHE_OWNER], ignore_errors=True)
os.environ[compilation_cache.DIRECTORY] = os.environ[_SESSION_CACHE_OWNER]
# Tests compile at XLA's CPU -O0 (this process and every subprocess, which inherit it): the
# suite spends most of its time compiling small programs that run for milliseconds, and -O0
# compiles them ~30 % faster. Both sides of every comparison within the suite compile alike;
# the tests against numbers recorded at norml's own level (the golden trainings, the cheetah's
# reference rollout) run in a subprocess without this flag (the production_environment fixture).
OPTIMIZATION_FLAG = "--xla_backend_optimization_level=0"
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {OPTIMIZATION_FLAG}".strip()
_session_cache = compilation_cache.cache_dir()  # None: NORML_COMPILATION_CACHE=off
if _session_cache is not None:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(_session_cache)
    # JAX skips programs that compile in under 1 s by default; the suite builds hundreds of those
    # (env steps, small evaluations) again and again: cache them too (measured ~8 % on a subset)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")


@pytest.fixture(scope="session")
def small_config():
    """The factory of the small TrainConfigs that fast tests train: `small_config(FIELDS, ...)`.

    `small_config(*layers, algo="norml", env="point-shaped", **fields)` resolves the (env, algo)
    preset with the field values of each layer (a test module's dict of small sizes, say), then
    `fields`, each overriding the one before, as `norml train --FIELD VALUE` flags would.
    """
    from norml.presets import resolve_config  # imported on use: conftest itself imports no JAX

    def make(*layers: dict, algo: str = "norml", env: str = "point-shaped", **fields):
        overrides: dict = {}
        for layer in (*layers, fields):
            overrides.update(layer)
        return resolve_config(env, algo, overrides=overrides)

    return make


@pytest.fixture(scope="session")
def production_environment() -> dict:
    """This process's environment without the optimization level the test session compiles at:
    for a subprocess that reproduces numbers recorded at norml's own level, bit for bit."""
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith("--xla_backend_optimization_level")]
    return {**os.environ, "XLA_FLAGS": " ".join(flags)}


@pytest.fixture
def fresh_programs():
    """The compiled programs kept per learner (spec, env, algorithm, networks), forgotten before
    and after the test.

    Tests share those programs across the session (most train the same few small structures).
    A test that patches traced code (a poisoned iteration) or counts compilations takes this
    fixture: a program traced before its patch would hide the patch, and one traced under it
    must not reach the next test.
    """
    from norml.training import programs  # imported on use: conftest itself imports no JAX

    programs.clear_programs()
    yield
    programs.clear_programs()
