"""The `norml` command line.

Each command lives in its own module (train, presets, eval, deploy for adapt, rollout and record,
figures, sweep), whose `add_parsers(sub)` adds its subparser(s) with `set_defaults(func=...)`;
installed packages add theirs through the entry points of `norml.commands` (norml.cli.extensions;
the reproduction's `experiment`, `claims` and `paper-figures`, for one). `main` parses, then
calls `args.func(args)`. Errors are handled once,
here: any `NormlError` (bad input: a config value, a run directory, a checkpoint, a CLI flag)
prints `norml: error: MESSAGE` and exits 2, a diverged training (`NonFiniteError`) exits 3, a
multi-process training that lost a process (`ProcessLost`) exits 4, and Ctrl-C exits 130. A
training stopped by SIGTERM or SIGINT with a checkpoint of the iteration it reached
(`Preempted`, resumable) exits 128 + the signal's number: 143 for SIGTERM, 130 for SIGINT, as
a shell reports a process that signal ended. Nothing below this layer imports norml.cli.
"""

from __future__ import annotations

import argparse
import os
import sys

from norml.cli import deploy, figures, presets, sweep, train
from norml.cli import eval as evaluate
from norml.cli.common import EXIT_INTERRUPTED, EXIT_NONFINITE, EXIT_PROCESS_LOST, EXIT_USAGE, Parser, overview
from norml.cli.extensions import add_extension_parsers
from norml.errors import NonFiniteError, NormlError, Preempted, ProcessLost

__all__ = ["build_parser", "main"]

COMMANDS = (train, presets, evaluate, deploy, figures, sweep)  # in the order --help lists them, extensions after


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="norml",
        description="No-Reward Meta Learning (NoRML) and MAML-RL in JAX.",
        epilog=overview(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    from norml import __version__

    parser.add_argument("--version", action="version", version=f"norml {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for command in COMMANDS:
        command.add_parsers(sub)
    add_extension_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return EXIT_USAGE
        from norml.compilation_cache import enable_compilation_cache

        enable_compilation_cache()  # before anything compiles; NORML_COMPILATION_CACHE=off turns it off
        return args.func(args)
    except NormlError as exc:  # bad input of any kind: one line, no traceback
        print(f"norml: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except NonFiniteError as exc:  # nothing of the diverged iteration was saved; resume with other settings
        print(f"norml: error: {exc}", file=sys.stderr)
        return EXIT_NONFINITE
    except ProcessLost as exc:  # a peer of a multi-process run died: resume every process
        print(f"norml: error: {exc}", file=sys.stderr, flush=True)
        sys.stdout.flush()
        # skip the interpreter's exit: jax.distributed's shutdown barrier would abort (SIGABRT) on the lost peer
        os._exit(EXIT_PROCESS_LOST)
    except Preempted as exc:  # checkpointed at the iteration reached: `--resume` continues exactly
        print(f"norml: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("norml: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
