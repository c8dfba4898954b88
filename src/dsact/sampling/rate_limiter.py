"""The rate limiter of asynchronous sampling (``--sampler ray-async``): it holds the replay
ratio -- updates per inserted env step -- at the configured one while samplers and the
learner run at their own speeds, as Reverb's ``SampleToInsertRatio`` limiter does for Acme.

The configured ratio is ``updates_per_iteration / samples_per_iteration`` (U / S: 1/20 for
the paper protocol, 1 for ``sample-efficient``). Counted in iterations, the learner has done
``N / U`` iterations' updates and the samplers have inserted ``E / S`` iterations' env steps;
the limiter keeps the two within ``tolerance`` iterations of each other:

    | N / U  -  E / S |  <=  tolerance                                    (R)

* the learner may run the next update(s) only if (R) still holds after them, else it waits
  for transitions (:meth:`RateLimiter.can_update`);
* a sampler is given its next chunk of env steps only if (R) holds once that chunk and every
  chunk still in flight are inserted, else it waits for the learner (:meth:`can_insert`).

So (R) holds at every moment of a run (the env steps in flight are counted before they are
inserted, and a chunk that is lost with its sampler only lowers E), and over a run of E env
steps the measured ratio N / E is U / S within ``tolerance * U / E``. The bound is checked
with integers (``S * N`` against ``U * E``), so it is exact. With ``tolerance >= 1`` neither
side can block the other for good: when the learner waits, a chunk of at most one
iteration's env steps still fits.

Pure Python, no Ray: the async sampler owns one, and the tests drive one with fake samplers
and a fake learner of different speeds.
"""

from __future__ import annotations


class RateLimiter:
    """Counts updates (``updates``, N) and inserted env steps (``inserted``, E) from the
    moment sampling starts after the warm-up, and says which side may go on (R)."""

    def __init__(self, updates_per_iteration: int, samples_per_iteration: int,
                 tolerance: int = 2):
        if min(updates_per_iteration, samples_per_iteration) < 1:
            raise ValueError("updates and samples per iteration must be positive")
        if tolerance < 1:
            raise ValueError(f"the ratio tolerance must be at least 1 iteration; got {tolerance}"
                             " (below it the learner and the samplers could wait for each"
                             " other for good)")
        self.u, self.s = int(updates_per_iteration), int(samples_per_iteration)
        self.tolerance = int(tolerance)
        self.updates = 0
        self.inserted = 0

    @property
    def ratio(self) -> float:
        """The configured updates per env step, U / S."""
        return self.u / self.s

    def _gap(self, updates: int, inserted: int) -> int:
        """(N / U - E / S) * U * S: the learner's lead over the data, in units of 1 / (U S)
        iterations."""
        return self.s * updates - self.u * inserted

    def can_update(self, k: int) -> bool:
        """Whether ``k`` more updates keep the learner within the tolerance of the data."""
        return self._gap(self.updates + k, self.inserted) <= self.tolerance * self.u * self.s

    def can_insert(self, steps: int, in_flight: int = 0) -> bool:
        """Whether a new chunk of ``steps`` env steps may be collected, with ``in_flight``
        env steps already asked for and not yet inserted."""
        slack = self.tolerance * self.u * self.s
        return -self._gap(self.updates, self.inserted + in_flight + steps) <= slack

    def updated(self, k: int) -> None:
        self.updates += int(k)

    def insert(self, steps: int) -> None:
        self.inserted += int(steps)

    def lead(self) -> float:
        """The learner's lead over the data in iterations, N / U - E / S (within
        +-tolerance)."""
        return self._gap(self.updates, self.inserted) / (self.u * self.s)

    def measured_ratio(self) -> float:
        """N / E: the updates per env step so far (nan before the first insert)."""
        return self.updates / self.inserted if self.inserted else float("nan")

    def state_dict(self) -> dict:
        return {"limiter_updates": self.updates, "limiter_inserted": self.inserted}

    def load_state_dict(self, state: dict) -> None:
        self.updates = int(state.get("limiter_updates", 0))
        self.inserted = int(state.get("limiter_inserted", 0))
