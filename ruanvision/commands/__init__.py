"""The subcommands of ``ruanvision``; each module exposes ``register(subparsers)``."""

from __future__ import annotations

import argparse


def add_rig_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--rig`` option every command that needs a rig shares."""
    parser.add_argument(
        "--rig", metavar="RIG", default=None,
        help="rig file (TOML), or the name of a shipped one such as ruan-3seg-sim "
             "(default: the simulated two-segment rig, calibration/ruan-sim.toml)")
