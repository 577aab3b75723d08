"""norml: No-Reward Meta Learning (Yang et al., AAMAS 2019) in JAX."""

__version__ = "0.1.0"

from norml.gymnasium_registry import register_gymnasium_envs as _register_gymnasium_envs

_register_gymnasium_envs()  # the norml/... Gymnasium ids exist once norml is imported

_DEPLOY_NAMES = ("load", "Agent", "AdaptedPolicy", "DeployError")


def __getattr__(name):  # `norml.load` and friends import JAX only when first used
    if name in _DEPLOY_NAMES:
        from norml import deploy

        return getattr(deploy, name)
    raise AttributeError(f"module 'norml' has no attribute {name!r}")
