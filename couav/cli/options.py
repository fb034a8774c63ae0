"""Options every subcommand spells the same way.

``--config FILE`` names the deployment file (TOML) that every couav process reads. The names
the deployment file had before (``--zenoh`` for the agent and the monitor, ``--deployment`` for
the router) are kept for one release: they still work, and say once on stderr that they are
going.
"""

from __future__ import annotations

import argparse
import sys

OLD_CONFIG_NAMES = ("--zenoh", "--deployment")


class _Deprecated(argparse.Action):
    """An old name of an option: stores into the new one's destination and says so."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        print(
            f"{parser.prog}: {option_string} is deprecated and goes in the next release: "
            "use --config",
            file=sys.stderr,
        )
        setattr(namespace, self.dest, values)


def add_config(parser: argparse.ArgumentParser, help: str | None = None) -> None:
    """``--config FILE``, the deployment file (and its old names, deprecated)."""
    parser.add_argument(
        "--config",
        metavar="FILE",
        help=help or "the deployment file (TOML) every couav process reads (docs/protocol.md)",
    )
    for old in OLD_CONFIG_NAMES:
        parser.add_argument(
            old, dest="config", metavar="FILE", action=_Deprecated, help=argparse.SUPPRESS
        )
