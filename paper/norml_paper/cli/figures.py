"""`norml paper-figures`: `norml figures` with the paper's headings and solve thresholds (norml_paper.figures)."""

from __future__ import annotations

from norml.cli import figures


def add_parsers(sub) -> None:
    """Add the `paper-figures` subparser to `sub` (the `norml` subparsers)."""
    parser = sub.add_parser(
        "paper-figures",
        help="norml figures with the paper's report headings and solve thresholds (solve fractions)",
        description=(
            "What `norml figures` draws, with report.md's headings naming the paper's figures and, for the "
            "paper's envs, each seed's solved flag and each algorithm's solve fraction in summary.json and "
            "report.md (norml_paper.figures.SOLVE_THRESHOLDS)."
        ),
    )
    figures.add_arguments(parser)
    parser.set_defaults(func=run)


def run(args) -> int:
    """Draw the figures of `args` (as `norml figures` parses them) with the paper's rules; exit code 0."""
    from norml_paper.figures import make_paper_figures

    return figures.run(args, make_paper_figures)
