"""Command-line interface ``pmpc-edu`` (console script registered in ``pyproject.toml``).

Commands::

    pmpc-edu scenario list              names of the packaged scenarios
    pmpc-edu scenario show NAME|PATH    every value with its unit, source and note

Each command is one pair: ``_add_<cmd>_parser(subparsers)`` registers its arguments and sets
``func=_cmd_<cmd>``; ``_cmd_<cmd>(args) -> int`` runs it. To add a command (``simulate``,
``reproduce``, ``montecarlo``, ``bench``), write the pair and append the adder to ``_COMMANDS``.
A :class:`ValueError` raised by a command is printed as one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import sys

from . import __version__

__all__ = ["main", "build_parser"]

#: Exit code for bad input (unknown scenario, malformed file), as argparse uses for bad usage.
EXIT_USAGE = 2


def _add_scenario_parser(subparsers) -> None:
    p = subparsers.add_parser("scenario", help="list or show scenario files")
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    sub.add_parser("list", help="names of the packaged scenarios")
    show = sub.add_parser("show", help="table of every value with unit, source and note")
    show.add_argument("scenario", metavar="NAME|PATH", help="packaged name or path to a .toml")
    p.set_defaults(func=_cmd_scenario)


def _cmd_scenario(args) -> int:
    from . import scenarios

    if args.action == "list":
        for name in scenarios.available():
            print(name)
        return 0
    print(scenarios.table(scenarios.load(args.scenario)))
    return 0


_COMMANDS = (_add_scenario_parser,)


def build_parser() -> argparse.ArgumentParser:
    """The ``pmpc-edu`` argument parser with one subparser per command."""
    parser = argparse.ArgumentParser(
        prog="pmpc-edu",
        description="Probabilistic nonlinear MPC of a USV, for teaching (after Cerci & Yalcin).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in _COMMANDS:
        add(subparsers)
    return parser


def main(argv=None) -> int:
    """Run ``pmpc-edu`` with ``argv`` (default ``sys.argv[1:]``); return the exit code.

    Returns 0 on success and 2 on bad input: a :class:`ValueError` from a command is printed as
    one line ``pmpc-edu: error: <message>`` on stderr, without a traceback. Bad usage is
    reported by argparse (usage line plus error) and also returns 2; ``--help`` returns 0.
    """
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: --help / --version (0) or bad usage (2)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    try:
        return args.func(args)
    except ValueError as exc:
        message = " ".join(str(exc).splitlines())
        print(f"pmpc-edu: error: {message}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
