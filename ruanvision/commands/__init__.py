"""The subcommands of ``ruanvision``; each module exposes ``register(subparsers)``."""

from __future__ import annotations

import argparse


def add_rig_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--rig`` option every command that needs a rig shares."""
    parser.add_argument(
        "--rig", metavar="RIG", default=None,
        help="rig file (TOML), or the name of a shipped one such as ruan-3seg-sim "
             "(default: the simulated two-segment rig, calibration/ruan-sim.toml)")


class EpilogHelpFormatter(argparse.HelpFormatter):
    """Wraps the description, keeps the epilog's layout (a file format, an example) and
    shows a default wherever there is one to show (not for flags and unset options)."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if text.startswith(("\n", " ")) or "\n  " in text:  # a laid-out epilog
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default not in (None, False, argparse.SUPPRESS) and "%(default)" not in text \
                and action.option_strings:
            text += " (default: %(default)s)"
        return text
