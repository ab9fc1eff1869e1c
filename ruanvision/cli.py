"""The ``ruanvision`` command: a thin layer of argparse over the library.

Each subcommand lives in its own module under :mod:`ruanvision.commands` and
exposes ``register(subparsers)``; its parser sets ``func`` to the function that
runs it. User mistakes (every :class:`RuanvisionError`) print one line on
stderr and exit with status 2; so does a file the system refuses (an ``OSError``
no command worded itself: permissions, a missing folder), or with status 1 where
the machine is at fault (a full disk, an I/O error); Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import sys
import textwrap
from collections.abc import Sequence
from typing import NoReturn

from . import __version__
from .commands import USER_OS_ERRORS
from .errors import RuanvisionError

#: Subcommand modules, in the order ``--help`` lists them.
COMMAND_MODULES = (
    "ruanvision.commands.campaign",
    "ruanvision.commands.dataset",
    "ruanvision.commands.track",
    "ruanvision.commands.predict",
    "ruanvision.commands.model",
    "ruanvision.commands.report",
    "ruanvision.commands.review",
    "ruanvision.commands.calibrate",
    "ruanvision.commands.cameras",
    "ruanvision.commands.driver",
    "ruanvision.commands.sim",
    "ruanvision.commands.rig",
)

EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows defaults (not "(default: None)" where there is none to show, nor where the
    help already says it); wraps each paragraph of a description, keeping indented
    lines (examples) as they are."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        out = []
        for para in text.split("\n\n"):
            if any(line.startswith((" ", "\t")) for line in para.splitlines()):
                out.append("\n".join(indent + line for line in para.splitlines()))
            else:
                out.append(textwrap.fill(" ".join(para.split()), width, initial_indent=indent,
                                         subsequent_indent=indent))
        return "\n\n".join(out)

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if action.default is None or action.default is False or action.default == [] or "default" in text:
            return text
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """Every (sub)command's parser: argparse makes subparsers of the parent's class,
    so they all show their defaults the same way."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def error(self, message: str) -> NoReturn:
        """A usage mistake: one line on stderr (not the whole usage), exit 2."""
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def _check_value(self, action: argparse.Action, value: object) -> None:
        """argparse's check of a choice, with the nearest choices for a misspelt one."""
        choices = action.choices
        if choices is None or value in choices:
            return
        names = [str(c) for c in choices]
        close = difflib.get_close_matches(str(value), names, n=3, cutoff=0.6)
        hint = f"; did you mean {' or '.join(map(repr, close))}?" if close else ""
        raise argparse.ArgumentError(
            action, f"invalid choice: {value!r}{hint} (choose from {', '.join(names)})")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="ruanvision",
        description="Measure the Ruǎn soft continuum robot with two calibrated cameras. "
                    "Every command runs on the simulated rig by default.",
    )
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
    except OSError as exc:
        # The system refused a file (permissions, a full disk, a folder gone) where no command
        # put its own message: one line naming the file, not a traceback.
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"ruanvision: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE if isinstance(exc, USER_OS_ERRORS) else EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
