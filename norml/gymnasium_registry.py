"""Registers the Gymnasium envs (ids `norml/...`) on `import norml`.

Entry points are strings, so registering imports neither JAX nor any simulator (MuJoCo
included): `gymnasium.make` imports an env's module only when that env is built.
"""

from __future__ import annotations

_ADAPTER = "norml.envs.gymnasium_adapter:FunctionalGymEnv"  # steps a registered functional env

# id -> (entry point, kwargs), one line per built-in Gymnasium env, as `norml.envs.register` would
# register them (tests/envs/test_registry.py checks that the two agree)
GYMNASIUM_ENVS: dict[str, tuple[str, dict[str, str]]] = {
    "norml/MovePoint-v0": ("norml.envs.gymnasium_envs:MovePointEnv", {}),
    "norml/CartpoleSensorBias-v0": ("norml.envs.gymnasium_envs:CartpoleSensorBiasEnv", {}),
    "norml/HalfCheetahMotor-v0": ("norml.envs.gymnasium_cheetah:HalfCheetahMotorEnv", {}),
    **{
        f"norml/{env_id}-v0": (_ADAPTER, {"env": name})
        for env_id, name in (
            ("AntSwap", "ant-swap"),
            ("HopperSwap", "hopper-swap"),
            ("WalkerSwap", "walker-swap"),
            ("HopperSensor", "hopper-sensor"),
            ("WalkerSensor", "walker-sensor"),
            ("AntReverse", "ant-reverse"),
            ("HopperReverse", "hopper-reverse"),
            ("WalkerReverse", "walker-reverse"),
            ("HalfCheetahReverse", "halfcheetah-reverse"),
        )
    },
}


def register_gymnasium_envs() -> None:
    """Idempotent: ids already in Gymnasium's registry are left as they are."""
    try:
        import gymnasium
    except ImportError:  # Gymnasium is only needed for the Gymnasium API, not for training
        return
    for env_id, (entry_point, kwargs) in GYMNASIUM_ENVS.items():
        if env_id not in gymnasium.registry:
            # no max_episode_steps: each env truncates at its own horizon (10 or 100 for the point)
            gymnasium.register(id=env_id, entry_point=entry_point, kwargs=dict(kwargs))
