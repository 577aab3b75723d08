"""The reproduction's `norml` commands: `experiment`, `claims` and `paper-figures`.

Each module's `add_parsers(sub)` is an entry point of the group `norml.commands` (pyproject.toml),
which norml.cli.extensions loads into the `norml` command line.
"""
