"""What every ``dsact`` command shares: the parser whose errors are one line and exit 2."""

from __future__ import annotations

import argparse

EXIT_USAGE = 2


class UsageError(Exception):
    """A command line argparse refused; printed as one line, exit 2."""


class Parser(argparse.ArgumentParser):
    """argparse, but errors are one line and exit 2."""

    def error(self, message):  # noqa: D401 - argparse API
        raise UsageError(message)
