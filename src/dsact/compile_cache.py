"""JAX's persistent compilation cache, on by default for dsact's trainers.

Compiling the update and the small jitted helpers costs seconds of every run's start (about
6 CPU-seconds of a Pendulum-v1 run on the 2-core dev machine); with the cache a later run of
the same shapes loads the compiled programs instead. Results do not change: a cached program
is the one XLA compiled for the same computation (tested: identical progress rows).

Where: ``$DSACT_COMPILATION_CACHE`` if set (``off`` turns it off), else
``$XDG_CACHE_HOME/dsact/jax/<machine>`` (``~/.cache`` without XDG_CACHE_HOME), one folder per
CPU model and feature set, so a home directory shared by different machines never hands one
machine another's code. A cache directory the user gave JAX itself (``JAX_COMPILATION_CACHE_DIR``
or ``jax.config``) is left as it is. JAX treats the cache as trusted code: keep it where only
you can write (dsact creates its folder with mode 0700). Bounded at 2 GiB (JAX evicts the least
recently used entries, under a file lock, so parallel runs share it safely).
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import platform
from pathlib import Path

import jax

log = logging.getLogger(__name__)

ENV_VAR = "DSACT_COMPILATION_CACHE"
MAX_BYTES = 2 << 30
_OFF = {"off", "0", "false", "no", "none", ""}


def machine_tag() -> str:
    """The CPU's architecture plus a hash of its model name and feature flags."""
    text = platform.machine() + platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("model name", "flags", "Features", "CPU part")):
                text += line
                if line.startswith(("flags", "Features")):
                    break
    except OSError:
        pass
    return f"{platform.machine() or 'cpu'}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"


def default_dir() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "dsact" / "jax" / machine_tag()


def enable() -> Path | None:
    """Point JAX at dsact's cache unless the user configured one or turned it off; returns
    the directory in use (None: no cache). Call before the first compilation; later calls,
    and calls after JAX initialised its cache, change nothing."""
    if jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir)  # the user's own setting
    value = os.environ.get(ENV_VAR)
    if value is not None and value.strip().lower() in _OFF:
        return None
    path = Path(value).expanduser() if value else default_dir()
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as e:  # a read-only home: run without the cache rather than fail
        log.debug("no compilation cache at %s: %s", path, e)
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    # the small helpers compile in well under JAX's default 1 s but add up to seconds
    settings = {"jax_persistent_cache_min_compile_time_secs": 0.0,
                "jax_persistent_cache_min_entry_size_bytes": -1}
    if importlib.util.find_spec("filelock") is not None:  # JAX needs it to bound the size
        settings["jax_compilation_cache_max_size"] = MAX_BYTES
    for name, v in settings.items():
        try:
            jax.config.update(name, v)
        except AttributeError:  # an older JAX without the option: its default stays
            log.debug("JAX has no %s", name)
    return path
