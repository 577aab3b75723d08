"""`norml claims`: the paper's section-6 claims checked on committed results (see norml_paper/claims/)."""

from __future__ import annotations

from pathlib import Path

from norml.cli.common import CliError


def add_parsers(sub) -> None:
    """Add the `claims` subparser to `sub` (the `norml` subparsers)."""
    claims = sub.add_parser(
        "claims",
        help="check the paper's section-6 claims on committed experiment results (a markdown table)",
        description=(
            "Read RESULTS/<experiment>/ (from `norml experiment NAME --out RESULTS/NAME`) and print one row per "
            "claim of the paper's section 6: what the paper reports, norml's final held-out returns (IQM, 95 % "
            "stratified-bootstrap CI, seeds) and the verdict. --readme FILE replaces the table between FILE's "
            "claims markers."
        ),
    )
    claims.add_argument("results", metavar="RESULTS", help="folder of experiment folders (e.g. results/)")
    claims.add_argument("--readme", metavar="FILE", help="write the table between this file's claims markers")
    claims.set_defaults(func=run)


def run(args) -> int:
    """Print the claims table of `args.results`, or write it into `args.readme`; exit code 0."""
    from norml_paper.claims import claims_table, markdown, write_readme_section

    if not Path(args.results).is_dir():
        raise CliError(f"results folder {args.results!r} does not exist")
    lines = markdown(claims_table(args.results))
    if args.readme:
        try:
            write_readme_section(args.readme, lines)
        except (OSError, ValueError) as exc:  # an unreadable README, or one without the claims markers
            raise CliError(str(exc)) from None
        print(f"wrote {len(lines) - 2} claims into {args.readme}")
    else:
        print("\n".join(lines))
    return 0
