"""Commands of other installed packages: the entry points of the group `norml.commands`.

An entry point's name is its command's name and its object a function `add_parsers(sub)` that
adds that command's subparser to `sub`, as norml's own command modules do. An extension that
fails to load or to add its parser, or whose name a command already has, is skipped with an
`ExtensionWarning`: the rest of `norml` keeps working.
"""

from __future__ import annotations

import argparse
import warnings
from importlib.metadata import EntryPoint, entry_points

GROUP = "norml.commands"


class ExtensionWarning(UserWarning):
    """An extension command that `norml` skips: it fails to load, or reuses a command's name."""


def extension_entry_points() -> list[EntryPoint]:
    """The installed entry points of GROUP, sorted by name (the order `norml --help` lists them)."""
    return sorted(entry_points(group=GROUP), key=lambda point: point.name)


def add_extension_parsers(sub: argparse._SubParsersAction) -> list[str]:
    """Add the subparser of every extension command to `sub`; returns the names of those added."""
    added = []
    for point in extension_entry_points():
        where = f"{point.value} (entry point {point.name!r} of {GROUP!r})"
        if point.name in sub.choices:
            warnings.warn(
                f"norml: skipped the command {where}: a command {point.name!r} exists", ExtensionWarning, stacklevel=2
            )
            continue
        try:
            point.load()(sub)
        except Exception as exc:  # any failure of a third party's code: skip it, not the whole command line
            # a parser it added before failing, and that parser's --help line
            sub.choices.pop(point.name, None)
            sub._choices_actions[:] = [action for action in sub._choices_actions if action.dest != point.name]
            warnings.warn(
                f"norml: skipped the command {where}: {type(exc).__name__}: {exc}", ExtensionWarning, stacklevel=2
            )
            continue
        added.append(point.name)
    return added
