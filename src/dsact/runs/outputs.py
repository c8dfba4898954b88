"""Files a command is about to write, checked before its work starts.

Every command that writes a file (``export``, ``eval --render-video``, ``robot eval --out``,
``robot figures``) checks the target first, so that a bad name costs one line and exit 2,
never the results of minutes of work, and never a file the user has: the target must be a
file name (not a directory) in an existing, writable directory, end in the suffix the command
writes, not be one of the command's inputs (the same file after resolving links), and not
exist already unless the command was given ``--overwrite`` -- whether the user named the file
or the command chose it (``dsact export``'s default beside the policy).

Every output is then written through :func:`writing` (or :func:`write_output`,
:func:`save_figure`): into a temp file beside the target, renamed over it only once complete,
so a full disk or a lost mount leaves no truncated file and costs one line
(:class:`OutputWriteError`, exit 2), never a traceback.

JSON that a command prints or writes holds no NaN or infinity (not JSON): :func:`to_json`
writes them as ``null``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from pathlib import Path

from ..errors import ConfigError
from . import serialization


class OutputWriteError(ConfigError):
    """An output that could not be written (a full disk, a read-only or lost directory);
    nothing was left at its path. The command line prints it as one line, exit 2."""


@contextlib.contextmanager
def writing(path: str | os.PathLike):
    """A binary file handle whose content replaces ``path`` only once complete
    (:func:`dsact.runs.serialization.atomic_file`); an ``OSError`` while writing becomes an
    :class:`OutputWriteError` naming the file, with nothing left at ``path``."""
    path = Path(path)
    try:
        with serialization.atomic_file(path) as f:
            yield f
    except OSError as exc:
        raise OutputWriteError(
            f"could not write {path} ({exc.strerror or exc}); nothing was written there: free"
            " space, or write elsewhere") from None


def write_output(path: str | os.PathLike, data: bytes | str) -> Path:
    """``data`` (text is UTF-8) as the whole content of ``path``, through :func:`writing`."""
    with writing(path) as f:
        f.write(data.encode() if isinstance(data, str) else data)
    return Path(path)


def save_figure(fig, path: str | os.PathLike, **savefig_kwargs) -> Path:
    """A matplotlib figure saved to ``path`` (its format from the suffix), through
    :func:`writing`."""
    path = Path(path)
    with writing(path) as f:
        fig.savefig(f, format=path.suffix.lstrip(".") or "png", **savefig_kwargs)
    return path


def check_output_file(path: str | os.PathLike, flag: str, suffixes: tuple[str, ...] = (),
                      inputs: tuple[str | os.PathLike, ...] = (), why: str = "",
                      overwrite: bool = False) -> Path:
    """``path`` as a :class:`Path` if a command may write it, else a :class:`ConfigError`
    naming ``flag``. ``suffixes``: the endings accepted (e.g. ``(".gif",)``), ``why`` what
    asks for them; ``inputs``: files the command reads, which the output must never replace;
    an existing file is replaced only with ``overwrite``. Writability is tried by creating
    and removing a temporary file beside the target, so nothing is left behind."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"cannot write {path} ({flag}): it is a directory; give a file name")
    for src in inputs:
        if same_file(path, src):
            raise ConfigError(f"{flag} {path} is the input {src}: writing it would replace the"
                              " file being read; give another name")
    if path.exists() and not overwrite:
        raise ConfigError(f"{path} ({flag}) exists already; add --overwrite to replace it, or"
                          " give another name")
    if suffixes and path.suffix.lower() not in suffixes:
        raise ConfigError(f"{flag} {path}: the file name must end in {' or '.join(suffixes)}"
                          + (f" ({why})" if why else ""))
    parent = path.parent
    if not parent.is_dir():
        raise ConfigError(f"cannot write {path} ({flag}): the directory {parent} does not exist;"
                          " create it first")
    try:
        fd, probe = tempfile.mkstemp(dir=parent, prefix=".dsact-probe-")
    except OSError as exc:
        raise ConfigError(f"cannot write {path} ({flag}): {exc.strerror or exc} in"
                          f" {parent}") from None
    os.close(fd)
    os.unlink(probe)
    return path


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether ``a`` and ``b`` name the same file: the same inode when both exist (links,
    hard links), else the same resolved path."""
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return a.resolve() == b.resolve()
    except OSError:
        return False


def to_json(obj, **kwargs) -> str:
    """``json.dumps(obj)`` with every NaN or infinite float written as ``null`` (JSON has
    neither): a rate of no event, a mean over nothing."""
    return json.dumps(_finite(obj), allow_nan=False, **kwargs)


def _finite(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj
