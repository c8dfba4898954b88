"""Run directories that two runs can never share: an exclusive lock, no silent reuse.

A run directory belongs to one run for that run's whole life:

* **Lock.** :func:`claim` takes an exclusive OS lock (``flock``) on ``RUN_DIR/.lock`` and
  holds it until :meth:`RunDirLock.release` (the trainer's ``close``) or the process ends --
  the kernel drops it on a crash or ``kill -9``, so a stale lock never blocks a resume. A
  second run on the same directory, from this process or another, is refused.
* **No reuse.** A directory that already holds files is refused unless the caller resumes it
  (``mode="resume"``) or asks to overwrite it (``mode="overwrite"``). Overwriting first moves
  every old entry into one hidden folder with single renames (under the lock) and then deletes
  that folder, so no file of the old run can be mixed into the new one, even after a crash
  half-way through the deletion.
* **Nothing on a failed start.** The directory is created only by :func:`claim`, which the
  trainer calls after the env and the config have been validated; :meth:`RunDirLock.abandon`
  removes what the claim created when the start fails later.

Default names (:func:`default_run_name`) are made unique in this process and against what
exists on disk; the lock is the guarantee across processes.
"""

from __future__ import annotations

import fcntl
import itertools
import os
import shutil
import time
from pathlib import Path

from .config import ConfigError

LOCK_NAME = ".lock"
_TRASH_PREFIX = ".overwritten-"
_handed_out: set[str] = set()  # default run paths given out by this process


class RunDirLock:
    """An exclusive lock on a run directory (see the module docstring)."""

    def __init__(self, run_dir: Path, fd: int, created: bool):
        self.run_dir, self._fd, self._created = run_dir, fd, created

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Give the directory up (the lock file stays; it is only a lock target)."""
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None

    def abandon(self) -> None:
        """Release, and remove the directory again if this claim created it and nothing but
        the lock file was written since (a start that failed after the claim)."""
        self.release()
        if self._created:
            try:
                (self.run_dir / LOCK_NAME).unlink(missing_ok=True)
                self.run_dir.rmdir()
            except OSError:
                pass


def run_files(run_dir: Path) -> list[str]:
    """The entries of ``run_dir`` that belong to a run (not the lock, not a leftover trash
    folder of an interrupted overwrite)."""
    if not run_dir.is_dir():
        return []
    return sorted(p.name for p in run_dir.iterdir()
                  if p.name != LOCK_NAME and not p.name.startswith(_TRASH_PREFIX))


def claim(run_dir: Path, mode: str = "new") -> RunDirLock:
    """Create (if needed) and lock ``run_dir`` for a run; ``mode`` is ``"new"`` (the
    directory must be empty or absent), ``"resume"`` (it must hold the run; checked by the
    caller) or ``"overwrite"`` (its old content is removed first). Raises
    :class:`ConfigError` naming the directory and what to do."""
    if mode not in ("new", "resume", "overwrite"):
        raise ValueError(f"unknown run directory mode {mode!r}")
    run_dir = Path(run_dir)
    created = not run_dir.exists()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(run_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise ConfigError(f"output directory {run_dir} is not writable ({exc.strerror});"
                          " choose another with --out") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise ConfigError(f"run directory {run_dir} is in use by another training run (it"
                          " holds the directory's lock); wait for it to finish, or choose"
                          " another --run-name") from None
    lock = RunDirLock(run_dir, fd, created)
    try:
        _write_owner(fd)
        existing = run_files(run_dir)
        if mode == "new" and existing:
            raise ConfigError(
                f"run directory {run_dir} already holds a run ({', '.join(existing[:4])}"
                f"{', ...' if len(existing) > 4 else ''}); continue it with"
                f" `dsact train --resume {run_dir}`, replace it with --overwrite, or choose"
                " another --run-name")
        if mode == "overwrite":
            _clear(run_dir)
        else:
            _remove_trash(run_dir)
    except BaseException:
        lock.release()
        raise
    return lock


def default_run_name(env_id: str, algo: str, seed: int, out: Path) -> str:
    """``<env>_<algo>_s<seed>_<YYYYmmdd-HHMMSS>``, with ``-2``, ``-3``, ... appended when that
    name was already handed out by this process or exists under ``out``."""
    base = f"{env_id.replace('/', '_')}_{algo}_s{seed}_{time.strftime('%Y%m%d-%H%M%S')}"
    for k in itertools.count(1):
        name = base if k == 1 else f"{base}-{k}"
        key = str((Path(out) / name).resolve())
        if key not in _handed_out and not (Path(out) / name).exists():
            _handed_out.add(key)
            return name
    raise AssertionError("unreachable")


def _write_owner(fd: int) -> None:
    """Record who holds the lock (for a person looking at the file; the flock decides)."""
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n".encode(), 0)


def _clear(run_dir: Path) -> None:
    """Move every run entry into one fresh trash folder (single renames), then delete it."""
    entries = run_files(run_dir)
    if entries:
        trash = run_dir / f"{_TRASH_PREFIX}{os.getpid()}-{time.time_ns()}"
        trash.mkdir()
        for name in entries:
            os.replace(run_dir / name, trash / name)
    _remove_trash(run_dir)


def _remove_trash(run_dir: Path) -> None:
    for p in run_dir.iterdir():
        if p.name.startswith(_TRASH_PREFIX):
            shutil.rmtree(p, ignore_errors=True)
