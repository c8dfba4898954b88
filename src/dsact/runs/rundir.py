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
* **Only a run's own files.** A directory is a run when it holds ``config.json``; what a run
  writes is :data:`RUN_ENTRIES`. Overwriting removes only those: a directory that also holds
  anything else (a user's notes, data), or holds files but is no run, is refused, whatever the
  mode, with a message that lists what is there.
* **Never the command's own input.** A directory that holds a file the command reads (the
  checkpoint or model a new run starts from) is never that command's output: ``--overwrite``
  would delete what is being read, so it is refused.
* **Nothing on a failed start.** The directory is created only by :func:`claim`, which the
  trainer calls after the env and the config have been validated; :meth:`RunDirLock.abandon`
  removes what the claim created when the start fails later, and :meth:`RunDirLock.discard`
  what a new run wrote before it failed with nothing to keep.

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

from ..errors import ConfigError

LOCK_NAME = ".lock"
_TRASH_PREFIX = ".overwritten-"
#: What a run writes in its directory (and ``dsact export``'s default outputs beside its
#: policies): the entries ``--overwrite`` may remove.
RUN_ENTRIES = frozenset({
    "config.json", "progress.csv", "learning_curve.png", "tb", "checkpoints",
    "policy_final.msgpack", "policy_best.msgpack", "policy_final.npz", "policy_best.npz",
    "policy_final.onnx", "policy_best.onnx"})
#: The file that makes a directory a run's.
RUN_MARKER = "config.json"
_handed_out: set[str] = set()  # default run paths given out by this process


class RunDirLock:
    """An exclusive lock on a run directory (see the module docstring)."""

    def __init__(self, run_dir: Path, fd: int, created: bool, fresh: bool = True):
        self.run_dir, self._fd, self._created = run_dir, fd, created
        self.fresh = fresh  # a new run starts here (mode new or overwrite), not a resumed one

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

    def discard(self) -> None:
        """Remove a new run's own entries (:data:`RUN_ENTRIES`) and release; the directory
        too if this claim created it. For a start that failed with nothing worth keeping."""
        if not self.fresh:
            raise ValueError("discard() is for a new run, not a resumed one")
        for name in run_files(self.run_dir):
            if name in RUN_ENTRIES:
                p = self.run_dir / name
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
        self.abandon()


def run_files(run_dir: Path) -> list[str]:
    """The entries of ``run_dir`` that belong to a run (not the lock, not a leftover trash
    folder of an interrupted overwrite)."""
    if not run_dir.is_dir():
        return []
    return sorted(p.name for p in run_dir.iterdir()
                  if p.name != LOCK_NAME and not p.name.startswith(_TRASH_PREFIX))


def claim(run_dir: Path, mode: str = "new", inputs: tuple[Path, ...] = ()) -> RunDirLock:
    """Create (if needed) and lock ``run_dir`` for a run; ``mode`` is ``"new"`` (the
    directory must be empty or absent), ``"resume"`` (it must hold the run; checked by the
    caller) or ``"overwrite"`` (its old content is removed first). ``inputs``: files the
    command reads, which a new or overwritten run directory must not hold. Raises
    :class:`ConfigError` naming the directory and what to do; a refused claim leaves the
    directory as it found it (no lock file, no folder)."""
    if mode not in ("new", "resume", "overwrite"):
        raise ValueError(f"unknown run directory mode {mode!r}")
    run_dir = Path(run_dir)
    if mode != "resume":
        for src in inputs:
            if _inside(Path(src), run_dir):
                raise ConfigError(
                    f"run directory {run_dir} holds {src}, which this command reads: a run"
                    " directory that holds the command's input is never its output"
                    f"{' (--overwrite would delete it)' if mode == 'overwrite' else ''};"
                    " choose another --run-name or --out")
    created = not run_dir.exists()
    lock_existed = (run_dir / LOCK_NAME).exists()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(run_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        if mode == "resume":
            raise ConfigError(
                f"run directory {run_dir} is not writable ({exc.strerror}); a resumed run"
                " writes into its own directory: make it writable, or continue a copy with"
                " `dsact train --init-from CHECKPOINT --out ELSEWHERE`") from None
        raise ConfigError(f"output directory {run_dir} is not writable ({exc.strerror});"
                          " choose another with --out") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise ConfigError(f"run directory {run_dir} is in use by another training run (it"
                          " holds the directory's lock); wait for it to finish, or choose"
                          " another --run-name") from None
    lock = RunDirLock(run_dir, fd, created, fresh=mode != "resume")
    try:
        _write_owner(fd)
        existing = run_files(run_dir)
        foreign = [name for name in existing if name not in RUN_ENTRIES]
        if existing and RUN_MARKER not in existing:
            raise ConfigError(
                f"{run_dir} holds files but no dsact run (no {RUN_MARKER}: {_listing(existing)});"
                " dsact writes a run only into a new or empty directory: choose another"
                " --run-name or --out")
        if foreign and mode != "resume":
            raise ConfigError(
                f"run directory {run_dir} holds files a run does not write"
                f" ({_listing(foreign)}); --overwrite removes only a run's own files, so"
                " move those away first, or choose another --run-name")
        if mode == "new" and existing:
            resume = (f"continue it with `dsact train --resume {run_dir}`, "
                      if (run_dir / "checkpoints").is_dir() else "")
            raise ConfigError(
                f"run directory {run_dir} already holds a run ({_listing(existing)}); {resume}"
                "replace it with --overwrite, or choose another --run-name")
        if mode == "overwrite":
            _clear(run_dir)
        else:
            _remove_trash(run_dir)
    except BaseException:
        lock.release()
        if not lock_existed:  # a refused start leaves no file of its own behind
            (run_dir / LOCK_NAME).unlink(missing_ok=True)
            if created:
                try:
                    run_dir.rmdir()
                except OSError:
                    pass
        raise
    return lock


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` lies in ``folder`` (after resolving links)."""
    try:
        return path.resolve().is_relative_to(folder.resolve())
    except OSError:
        return False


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


def _listing(names: list[str]) -> str:
    return ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")


def _write_owner(fd: int) -> None:
    """Record who holds the lock (for a person looking at the file; the flock decides)."""
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n".encode(), 0)


def _clear(run_dir: Path) -> None:
    """Move every run entry into one fresh trash folder (single renames), then delete it
    (:func:`claim` has checked that the directory holds nothing else)."""
    entries = [name for name in run_files(run_dir) if name in RUN_ENTRIES]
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
