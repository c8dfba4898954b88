"""What a training run needs from the terminal and the process: stopping signals, progress
output, the user's callback. Nothing here knows the algorithm or the loop."""

from __future__ import annotations

import signal
import sys
import threading
import time
from typing import Any, Callable

from ..errors import ConfigError

Callback = Callable[[dict[str, Any]], Any]


class Signals:
    """SIGINT/SIGTERM, while installed: the first one is recorded in :attr:`received` (the
    loop checkpoints and stops at its next safe point); a second one aborts at once
    (KeyboardInterrupt; the atomic writers leave no half-written file). Installed only in the
    main thread (Python delivers signals there); elsewhere :attr:`received` stays None."""

    def __init__(self):
        self.received: str | None = None
        self._old: dict = {}

    def install(self) -> None:
        self.received, self._old = None, {}
        if threading.current_thread() is not threading.main_thread():
            return

        def handler(signum, frame):
            if self.received is not None:
                self.restore()
                raise KeyboardInterrupt(f"second {signal.Signals(signum).name}")
            self.received = signal.Signals(signum).name
            print(f"dsact: {self.received} received: writing a checkpoint and stopping"
                  " (send it again to abort at once)", file=sys.stderr, flush=True)

        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, handler)

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}


def as_callback(callback) -> Callback | None:
    """``learn(callback=...)``'s argument as one callback: None, a function of ``info``, or
    a list of them (called in order, as SB3 takes a list; training stops when any returns
    ``False``). Anything else is a :class:`ConfigError`."""
    if callback is None or callable(callback):
        return callback
    if isinstance(callback, (list, tuple)) and all(callable(c) for c in callback):
        funcs = list(callback)

        def each(info):
            stops = [f(info) is False for f in funcs]
            return False if any(stops) else None
        return each
    raise ConfigError(f"callback must be a function of info or a list of them; got"
                      f" {type(callback).__name__}")


def stop_requested(callback: Callback | None, info: dict) -> bool:
    """Call the user's callback; True when it asks to stop (returns ``False``)."""
    return callback is not None and callback(info) is False


def say(line: str) -> None:
    """A line for the person at the terminal, above the progress bar if one is drawn."""
    from tqdm.auto import tqdm
    tqdm.write(line, file=sys.stderr)


def progress_bar(enabled: bool, **kw):
    """A tqdm bar on a terminal; elsewhere (a redirected log) a plain line every
    :data:`PlainProgress.every_s` seconds, so logs get no carriage-return redraws."""
    from tqdm.auto import tqdm
    if enabled and not sys.stderr.isatty():
        return PlainProgress(**kw)
    return tqdm(disable=not enabled, dynamic_ncols=True, unit="it", **kw)


class PlainProgress:
    """The slice of tqdm's interface the trainers use, printing plain lines to stderr."""

    every_s = 30.0

    def __init__(self, total: int, initial: int = 0, desc: str = ""):
        self.total, self.n, self.desc = total, initial, desc
        self._start_n, self._t0 = initial, time.perf_counter()
        self._last, self._postfix = self._t0, ""

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.perf_counter()
        if now - self._last >= self.every_s:
            self._last = now
            rate = (self.n - self._start_n) / max(now - self._t0, 1e-9)
            print(f"{self.desc}: iteration {self.n}/{self.total} ({100 * self.n / self.total:.0f}%),"
                  f" {rate:.1f} it/s{self._postfix}", file=sys.stderr, flush=True)

    def set_postfix(self, **kw) -> None:
        self._postfix = "".join(f", {k.replace('_', ' ')} {v}" for k, v in kw.items())

    def close(self) -> None:
        pass
