"""norml.cli.extensions: commands of other packages through the `norml.commands` entry points."""

from importlib.metadata import EntryPoint

import pytest

from norml.cli import build_parser, extensions, main
from norml.cli.extensions import GROUP, ExtensionWarning

EXTENSION = """
def add_parsers(sub):
    hello = sub.add_parser("hello", help="say hello")
    hello.set_defaults(func=lambda args: print("hello from an extension") or 0)


def add_then_fail(sub):
    sub.add_parser("half-added", help="a parser added before its extension fails")
    raise RuntimeError("the extension is broken")
"""


@pytest.fixture
def installed(monkeypatch, tmp_path):
    """installed(NAME=VALUE, ...): the entry points of GROUP are these, with module `toy_extension` importable."""
    (tmp_path / "toy_extension.py").write_text(EXTENSION)
    monkeypatch.syspath_prepend(str(tmp_path))

    def install(**points: str) -> None:
        chosen = [EntryPoint(name.replace("_", "-"), value, GROUP) for name, value in points.items()]
        monkeypatch.setattr(extensions, "entry_points", lambda group: chosen if group == GROUP else [])

    return install


def _commands(parser):
    (action,) = (a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return action


def test_an_extension_command_runs_through_norml(installed, capsys):
    installed(hello="toy_extension:add_parsers")
    assert main(["hello"]) == 0
    assert capsys.readouterr().out == "hello from an extension\n"


def test_an_extension_that_fails_to_load_is_skipped_with_a_warning(installed, capsys):
    installed(
        hello="toy_extension:add_parsers",
        missing="no_such_module_of_norml:add_parsers",
        half_added="toy_extension:add_then_fail",
    )
    with pytest.warns(ExtensionWarning) as warned:
        parser = build_parser()
    broken, missing = (str(w.message) for w in warned)  # in the entry points' name order
    assert "'half-added'" in broken and "RuntimeError: the extension is broken" in broken
    assert "'missing'" in missing and "ModuleNotFoundError" in missing
    commands = _commands(parser)
    assert "hello" in commands.choices and not {"missing", "half-added"} & set(commands.choices)
    assert "half-added" not in parser.format_help()  # nor its --help line
    with pytest.warns(ExtensionWarning):
        assert main(["hello"]) == 0  # the rest keeps working
    assert capsys.readouterr().out == "hello from an extension\n"


def test_an_extension_that_reuses_a_command_name_is_skipped_with_a_warning(installed, capsys):
    installed(figures="toy_extension:add_parsers", hello="toy_extension:add_parsers")
    with pytest.warns(ExtensionWarning, match="'figures'.*a command 'figures' exists"):
        parser = build_parser()
    commands = _commands(parser).choices
    assert "hello" in commands
    assert commands["figures"].get_default("func").__module__ == "norml.cli.figures"  # norml's own, untouched


def test_the_reproduction_is_an_installed_extension():
    names = {point.name: point.value for point in extensions.extension_entry_points()}
    assert names == {
        "claims": "norml_paper.cli.claims:add_parsers",
        "experiment": "norml_paper.cli.experiment:add_parsers",
        "paper-figures": "norml_paper.cli.figures:add_parsers",
    }
