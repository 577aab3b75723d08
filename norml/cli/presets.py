"""`norml presets`: each (env, algo) preset and its values."""

from __future__ import annotations


def add_parsers(sub) -> None:
    sub.add_parser("presets", help="list the presets and their values").set_defaults(func=run)


def run(args) -> int:
    from norml.envs import env_defaults
    from norml.presets import PRESETS

    for (env, algo), values in PRESETS.items():
        shown = ", ".join(f"{k}={v}" for k, v in {**env_defaults(env), **values}.items())
        print(f"{env}/{algo}: {shown}")
    return 0
