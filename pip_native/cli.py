"""The ``pip-native`` command line. Each subcommand lives in ``pip_native/commands/<name>.py`` and exposes
``add_parser(subparsers)`` (which sets ``func`` on its parser; ``closed-loop`` lives in ``closed_loop.py``) ; this
file only assembles them."""

from __future__ import annotations

import argparse
import importlib
import sys

#: subcommands in the order ``--help`` lists them
COMMANDS: tuple = ("demo", "simulate", "preprocess", "train", "evaluate", "export", "plan", "closed-loop")


class UserError(Exception):
    """A problem the user can fix (wrong path, wrong format, missing extra): printed without a traceback."""


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="pip-native",
        description="Planning-informed trajectory prediction (PiP): simulate or read highway traffic, "
                    "preprocess it, train and evaluate predictors, and plan with them.")
    parser.add_argument("--version", action="version", version=f"pip-native {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"pip_native.commands.{name.replace('-', '_')}").add_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"pip-native {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pip-native {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
