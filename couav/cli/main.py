"""The ``couav`` program: one entry point, one thin module per subcommand.

Each subcommand module under ``couav/cli/`` defines ``register(subparsers)``,
which adds its parser and sets ``func`` to a function ``(args) -> int``. The
module parses, calls one library function and prints; it holds no logic.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from couav.errors import CouavError, Problem, ValidationError
from couav.supervise import stop_with_parent

# Subcommand modules, in the order ``couav --help`` lists them. A module that is
# not there yet is skipped, so the CLI grows with the library.
SUBCOMMANDS = (
    "router",
    "sim",
    "agent",
    "fleet",
    "cmd",
    "task",
    "plan",
    "energy",
    "monitor",
    "demo",
    "mesh",
)


class OneLineParser(argparse.ArgumentParser):
    """Wrong arguments: one line naming the problem, exit 2, never a traceback."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="couav", description="couav: a platform for cooperative UAV fleets")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"couav.cli.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"couav.cli.{name}":
                continue
            raise
        module.register(sub)
    return parser


def _in_flags(e: ValidationError, func) -> ValidationError:
    """The error with each library field the user set by a flag named by that flag: a subcommand
    module's ``FLAGS`` maps field paths (``n_uavs``) to its options (``--uavs``)."""
    flags = getattr(sys.modules.get(func.__module__), "FLAGS", {})
    return (
        ValidationError([Problem(flags.get(p.path, p.path), p.message) for p in e.problems])
        if flags
        else e
    )


def main(argv: list[str] | None = None) -> int:
    stop_with_parent()  # started by a supervisor: never outlive it
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return int(args.func(args) or 0)
    except ValidationError as e:
        print(f"couav {args.command}: error: {_in_flags(e, args.func)}", file=sys.stderr)
        return 1
    except CouavError as e:
        print(f"couav {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
