"""What every ``dsact`` command shares: the parser whose errors are one line and exit 2."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

EXIT_USAGE = 2


class UsageError(Exception):
    """A command line argparse refused; printed as one line, exit 2."""


class Parser(argparse.ArgumentParser):
    """argparse, but errors are one line and exit 2."""

    def error(self, message):  # noqa: D401 - argparse API
        raise UsageError(message)


class HELP_FORMAT(argparse.HelpFormatter):
    """Every subcommand's help ends each flag's text with its default (``--help`` shows what
    a run uses), unless the text says it already or there is none (an off switch, no value)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" not in text and action.default not in (None, False, [], argparse.SUPPRESS)
                and action.option_strings):
            text += " (default: %(default)s)"
        return text


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (a count)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer; got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer; got {value}")
    return value


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0 (a duration, a rate); nan and inf are refused,
    as a loop that runs for ``nan`` seconds never ends."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number; got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive, finite number; got {text}")
    return value


def add_policy_argument(p: argparse.ArgumentParser, dest: str = "source",
                        optional: bool = False) -> None:
    """The POLICY argument and ``--which`` of every command that plays a policy."""
    p.add_argument(dest, nargs="?" if optional else None, type=Path, default=None,
                   metavar="POLICY",
                   help="a run directory, a policy_*.msgpack, a checkpoint"
                        " (RUN/checkpoints/ckpt_*.msgpack) or an exported .npz")
    p.add_argument("--which", choices=("final", "best"), default=None,
                   help="with a run directory: its policy_final or policy_best (default: final)")


def which(args, source: Path | None) -> str:
    """``--which`` checked against the POLICY it applies to: a run directory's choice; given
    with a file, it is refused rather than ignored."""
    from ..errors import ConfigError

    if args.which is not None and source is not None and not source.is_dir():
        raise ConfigError(f"--which {args.which} chooses a run directory's policy; {source} is"
                          " a file: drop --which, or give the run directory")
    return args.which or "final"
