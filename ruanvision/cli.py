"""The ``ruanvision`` command: a thin layer of argparse over the library.

Each subcommand lives in its own module under :mod:`ruanvision.commands` and
exposes ``register(subparsers)``; its parser sets ``func`` to the function that
runs it. User mistakes (every :class:`RuanvisionError`) print one line on
stderr and exit with status 2; Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from . import __version__
from .errors import RuanvisionError

#: Subcommand modules, in the order ``--help`` lists them.
COMMAND_MODULES = (
    "ruanvision.commands.campaign",
    "ruanvision.commands.dataset",
    "ruanvision.commands.review",
    "ruanvision.commands.sim",
    "ruanvision.commands.rig",
)

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows defaults and keeps the descriptions' line breaks."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ruanvision",
        description="Measure the Ruǎn soft continuum robot with two calibrated cameras. "
                    "Every command runs on the simulated rig by default.",
        formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"ruanvision {__version__}")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except RuanvisionError as exc:
        print(f"ruanvision: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("ruanvision: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # Output piped into `head` and the like: not an error of ours.
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
