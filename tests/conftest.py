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
