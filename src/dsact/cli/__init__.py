"""The ``dsact`` command, one module per subcommand: ``train``, ``eval``, ``export``,
``deploy``, ``robot``, ``bench`` and ``suite``; each adds its parser and runs through the
public API.

Every field of :class:`~dsact.config.RunConfig` and of the algorithm config classes is a
``train`` flag (``--critic-lr 3e-4``, ``--no-twin-critics``), with its docstring as help,
grouped by which algorithms read it; a flag the chosen ``--algo`` does not read is refused.
Bad input -- an unknown option, an unknown env id, a discrete or unbounded action space, a
non-positive count, a file that is not a policy -- prints ONE line ``dsact: error: ...`` and
exits with code 2.
"""

from __future__ import annotations

import argparse
import sys

from . import bench, deploy, eval as eval_, export, robot, suite, train
from .common import EXIT_USAGE, Parser, UsageError

#: The subcommands in the order ``dsact --help`` lists them.
COMMANDS = {"train": train, "eval": eval_, "export": export, "robot": robot, "deploy": deploy,
            "bench": bench, "suite": suite}


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    p = Parser(prog="dsact", description="DSAC-T in JAX: train, evaluate, benchmark.")
    p.add_argument("--version", action="version", version=f"dsact {__version__}")
    sub = p.add_subparsers(dest="command", parser_class=Parser, required=True)
    for module in COMMANDS.values():
        module.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from ..errors import ConfigError
    from ..policy.runtime import PolicyFileError
    from ..runs.serialization import FileFormatError

    try:
        args = build_parser().parse_args(_joined_train_args(sys.argv[1:] if argv is None else argv))
        return COMMANDS[args.command].run(args)
    except (UsageError, ConfigError, FileFormatError, PolicyFileError) as exc:
        print(f"dsact: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("dsact: interrupted", file=sys.stderr)
        return 130


def _joined_train_args(argv: list[str]) -> list[str]:
    """``--train-args '--no-tensorboard'`` as ``--train-args=--no-tensorboard``: argparse
    takes a value that starts with ``-`` for a flag of its own, and a quoted string of
    flags is what ``--train-args`` is for."""
    argv = list(argv)
    for i, a in enumerate(argv[:-1]):
        if a == "--train-args":
            argv[i:i + 2] = [f"--train-args={argv[i + 1]}"]
            break
    return argv


if __name__ == "__main__":
    sys.exit(main())
