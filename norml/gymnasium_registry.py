"""Registers the Gymnasium envs (ids `norml/...`) on `import norml`.

Entry points are strings, so registering imports neither JAX nor any simulator (MuJoCo
included): `gymnasium.make` imports an env's module only when that env is built.
"""

from __future__ import annotations

# id -> entry point; one line per Gymnasium env (the half cheetah's module adds its own here)
GYMNASIUM_ENVS: dict[str, str] = {
    "norml/MovePoint-v0": "norml.envs.gymnasium_envs:MovePointEnv",
    "norml/CartpoleSensorBias-v0": "norml.envs.gymnasium_envs:CartpoleSensorBiasEnv",
    "norml/HalfCheetahMotor-v0": "norml.envs.gymnasium_cheetah:HalfCheetahMotorEnv",
}


def register_gymnasium_envs() -> None:
    """Idempotent: ids already in Gymnasium's registry are left as they are."""
    try:
        import gymnasium
    except ImportError:  # Gymnasium is only needed for the Gymnasium API, not for training
        return
    for env_id, entry_point in GYMNASIUM_ENVS.items():
        if env_id not in gymnasium.registry:
            # no max_episode_steps: each env truncates at its own horizon (10 or 100 for the point)
            gymnasium.register(id=env_id, entry_point=entry_point)
