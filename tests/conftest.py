import os

import pytest

# Tests run on the CPU with XLA's default single-device setup, whatever the machine has.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# and compile afresh: the tests that run `norml` in-process must not read or fill the user's cache
os.environ.setdefault("NORML_COMPILATION_CACHE", "off")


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
