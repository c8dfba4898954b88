"""Sampling and evaluation on Ray actors (``--sampler ray --num-samplers N``, ``--evaluator
ray``; ``pip install 'dsact[ray]'``).

Each of the N actors (:class:`SamplerWorker`) owns ``num_envs / N`` envs (either backend) in
a :class:`~dsact.sampling.vector.VectorSampler`; the learner stays in the driver. Per iteration the
driver puts the actor's parameters (numpy arrays) in Ray's object store once, asks every
sampler for its share of the steps and waits for all of them (``ray.wait``), while the update
it dispatched just before runs on the driver's device: the policy lags the learner by one
update, as with the local sampler.

**Exact mode.** The driver draws every random number the samplers use -- the warm-up's
uniform actions and the exploration noise of ``host_act`` -- from the trainer's own
generators, in the local sampler's order, and sends each sampler its rows. Env i of the run
(sampler i // m, its env i % m) is seeded ``seed + i`` as in the local sampler, and the
transitions come back in the local, step-major order. So a Ray run produces the transitions
of a local run with the same ``num_envs``: exactly the same when every sampler's action batch
has the local one's shape (one sampler; BLAS may round a 1-row product differently from a
2-row one), and the same in distribution otherwise.

**A sampler that dies** (node lost, process killed) is replaced by a new actor with the same
share; its envs start new episodes from a fresh seed (the only departure from the exact
mode), the steps it owed are collected again and the run goes on. Three deaths in a row of
the same sampler stop the run with :class:`SamplerFailedError`.

**Asynchronous mode** (``--sampler ray-async``, :class:`AsyncRaySampler`). The samplers step
their envs continuously, each with the newest actor it has received, in chunks of its share of
one iteration's env steps (two chunks queued per sampler, so it starts the next as soon as it
returns one); the learner updates as fast as the :class:`~dsact.sampling.rate_limiter.RateLimiter`
lets it, which holds updates per inserted env step at ``updates_per_iteration /
samples_per_iteration`` within ``--ratio-tolerance`` iterations, blocking whichever side is
faster. Weights travel by version: the driver puts the actor in the object store only when
a sampler is about to get a chunk and lacks the newest version. Each row logs the policy lag
(the learner's updates at insertion minus the updates of the actor that collected the chunk),
the measured updates per env step and the sampler replacements. Not bit-reproducible (which
sampler returns first depends on timing, and the samplers draw their own exploration noise);
a checkpoint waits for every chunk in flight, so its buffer, counters, limiter and weights
are exact, and a resumed run goes on from them.

**Evaluation on a Ray actor** (:class:`RayEvaluator`). At an evaluation the driver sends the
actor's parameters to one :class:`EvalWorker` and goes on training; the worker plays the
evaluation episodes with the same jitted deterministic policy, envs and start states as the
local evaluator, so the returns are the local run's. The row is logged when they are back (at
the latest before the next checkpoint and at the end of the run), with the training figures
and ``wall_s`` of the iteration evaluated, and ``policy_best`` is that iteration's policy. A
worker that dies is replaced and the evaluations it had are sent again.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import sys
import threading
from typing import Any

import numpy as np

from .. import registry
from ..config import Config, ConfigError, config_from_dict
from .rate_limiter import RateLimiter
from .vector import EpisodeCounters, HostPolicy, UniformPolicy

#: replacements in a row of one sampler before the run stops
MAX_CONSECUTIVE_RESTARTS = 3
_RESTART_SEED_STRIDE = 104_729  # a prime: a replaced sampler's envs get seeds no env had


class SamplerFailedError(RuntimeError):
    """A Ray sampler (or the Ray evaluator) died again and again (its env crashes, or its
    nodes are gone)."""


def _ray():
    try:
        import ray
    except ImportError:
        raise ConfigError("--sampler ray and --evaluator ray need Ray: pip install 'dsact[ray]'") from None
    return ray


#: Seconds a joined Ray head gets to answer ``ray.init`` before the command gives up (Ray
#: itself retries for many minutes, deaf to Ctrl-C).
RAY_CONNECT_TIMEOUT_S = 60.0
#: HTTP/2's client preface and an empty SETTINGS frame: a Ray head (gRPC) answers with a
#: SETTINGS frame, an HTTP/1 server (the dashboard's port, say) with anything else.
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


def _connect(ray, address: str | None) -> bool:
    """Start (or join) Ray unless this process is connected already; True if it started it.
    A ``host:port`` address is tried first (3 s: a TCP connection, then whether a gRPC
    server answers, as a Ray head does); joining it then gets
    :data:`RAY_CONNECT_TIMEOUT_S`, and SIGINT/SIGTERM end the wait with one line (Ray's
    own connection loop ignores both)."""
    if ray.is_initialized():
        return False
    if address and address not in ("auto", "local"):
        check_reachable(address)
        with stoppable_wait(f"joining the Ray cluster at {address}", RAY_CONNECT_TIMEOUT_S):
            ray.init(address=address, include_dashboard=False, logging_level="warning")
        return True
    ray.init(address=address or None, include_dashboard=False, logging_level="warning")
    return True


def check_reachable(address: str, timeout: float = 3.0) -> None:
    """Raise :class:`ConfigError` unless a TCP connection to ``address`` (``host:port`` or
    ``ray://host:port``) opens within ``timeout`` seconds and a gRPC (HTTP/2) server answers
    there, as a Ray head's GCS or its client server does."""
    import socket

    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigError(f"--ray-address {address!r}: give host:port of the Ray head (e.g."
                          " 127.0.0.1:6379, as `ray start --head` prints it), or auto")
    try:
        conn = socket.create_connection((host.strip("[]"), int(port)), timeout=timeout)
    except OSError as exc:
        raise ConfigError(f"cannot reach a Ray cluster at {address} ({exc.strerror or exc});"
                          " start one with `ray start --head` there, or check --ray-address") from None
    reply = b""
    with conn:
        try:
            conn.sendall(_H2_PREFACE)
            while len(reply) < 9:
                chunk = conn.recv(64)
                if not chunk:
                    break
                reply += chunk
        except OSError:
            pass
    if len(reply) < 9 or reply[3] != 0x04:  # the frame header's type byte: SETTINGS
        said = (f"it answered {reply[:24]!r}" if reply else "it answered nothing")
        raise ConfigError(f"{address} is no Ray head: something listens there, but not Ray's"
                          f" gRPC server ({said}); the dashboard's port (8265) is not the"
                          " head's: give the address `ray start --head` prints (port 6379 by"
                          " default), or auto")


@contextlib.contextmanager
def stoppable_wait(what: str, timeout: float):
    """Run the block (a call that may wait in C code that ignores signals, as ``ray.init``
    does) so that SIGINT or SIGTERM, or ``timeout`` seconds, end the process with one line
    and exit code 2. The signals' own handlers are put back afterwards. Only in the main
    thread (where signals arrive); elsewhere the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    done = threading.Event()
    names = {int(sig): sig.name for sig in (signal.SIGINT, signal.SIGTERM)}
    # Python's C-level handler writes the signal's number to the wake-up fd at once, even
    # while the main thread is stuck in C code; the watcher reads it there.
    old_fd = signal.set_wakeup_fd(write_fd)
    old = {sig: signal.signal(sig, lambda *_: None) for sig in (signal.SIGINT, signal.SIGTERM)}

    def watch():
        ready, _, _ = select.select([read_fd], [], [], timeout)
        if done.is_set():
            return
        if ready:
            sig = os.read(read_fd, 1)
            why = f"stopped by {names.get(sig[0], 'a signal') if sig else 'a signal'}"
        else:
            why = f"no answer within {timeout:g} s"
        print(f"dsact: error: {why} while {what}; nothing was started", file=sys.stderr,
              flush=True)
        os._exit(2)

    watcher = threading.Thread(target=watch, daemon=True, name="dsact-stoppable-wait")
    watcher.start()
    try:
        yield
    finally:
        done.set()
        os.write(write_fd, b"\0")  # wake the watcher: it sees done and returns
        watcher.join()
        signal.set_wakeup_fd(old_fd)
        for sig, handler in old.items():
            signal.signal(sig, handler)
        os.close(read_fd)
        os.close(write_fd)


def _check_cpus(ray, need: int, what: str, close) -> None:
    cpus = ray.cluster_resources().get("CPU", 0)
    if cpus < need:
        close()
        raise ConfigError(f"{what} need {need} CPUs in the Ray cluster; it has {cpus:g}: lower"
                          " --num-samplers, use --evaluator local, or add nodes (ray start --address)")


def _started(ray, refs, close) -> None:
    """Wait until the actors are built; an env only this script knows gets a clear error."""
    try:
        ray.get(refs)
    except ray.exceptions.RayActorError as exc:
        close()
        cause = [ln for ln in str(exc).strip(" )\n").splitlines() if ln.strip()][-1]
        raise ConfigError(
            f"the Ray actors could not start ({cause.strip()}). An env registered only in this"
            " script is unknown to Ray's processes: name it as 'my_module:MyEnv-v0'") from None


class _Worker:
    """What the driver asks every Ray actor class here: its process id (tests kill it)."""

    def pid(self) -> int:
        import os
        return os.getpid()


class SamplerWorker(_Worker):
    """The Ray actor's class: a VectorSampler over envs ``seed + first_env + j`` and the
    algorithm's numpy ``host_act``. Plain Python; :class:`RaySampler` wraps it."""

    def __init__(self, config: dict, spec: dict, first_env: int, num_envs: int, seed: int):
        from ..envs import EnvSpec, make_run_env
        from .vector import VectorSampler

        cfg, spec = config_from_dict(config), EnvSpec.from_dict(spec)
        rc = cfg.run
        self.algo = registry.algorithm_for_run(cfg, spec)
        self.first_env = first_env
        # the asynchronous mode's actor and exploration noise (drawn here, not by the driver)
        self.params, self.version = None, -1
        self.rng = np.random.default_rng([seed, first_env, 1])
        self.sampler = VectorSampler(
            [lambda: make_run_env(rc) for _ in range(num_envs)],
            seed + first_env, rc.env_id, rc.reward_scale, obs_shape=spec.obs_shape)

    def collect(self, steps_per_env: int, params: Any, tape: np.ndarray):
        """``tape`` (steps, envs, act_dim): the uniform actions (``params`` None) or the
        exploration noise of each step. Returns (transitions, finished episode returns)."""
        rows = iter(tape)
        if params is None:
            policy = lambda obs: next(rows)  # noqa: E731
        else:
            noise = _NoiseTape(rows)
            policy = lambda obs: self.algo.host_act(params, np.asarray(obs, np.float32), noise)  # noqa: E731
        out = self.sampler.collect(steps_per_env, policy)
        return out, self.sampler.pop_episode_returns()

    def run(self, steps_per_env: int, version: int, params: Any = None):
        """The asynchronous mode's chunk: ``steps_per_env`` steps of every env with the actor
        of ``version`` (``params``, or the one kept from an earlier call when None). Returns
        (transitions, finished episode returns, the actor's version)."""
        if params is not None:
            self.params, self.version = params, version
        act, rng = self.algo.host_act, self.rng
        out = self.sampler.collect(
            steps_per_env, lambda obs: act(self.params, np.asarray(obs, np.float32), rng))
        return out, self.sampler.pop_episode_returns(), self.version

    def restart(self, seed: int) -> None:
        self.sampler.restart(seed + self.first_env)

    def node_id(self) -> str:
        """The Ray node this actor runs on (hex)."""
        import ray
        return ray.get_runtime_context().get_node_id()


class _NoiseTape:
    """Stands in for the generator ``host_act`` draws its noise from (one
    ``standard_normal((n, act_dim), float32)`` per call, see OffPolicyLearner.host_act): it
    hands out the rows the driver drew."""

    def __init__(self, rows):
        self._rows = rows

    def standard_normal(self, shape, dtype=np.float64):
        row = next(self._rows)
        if row.shape != tuple(shape):
            raise RuntimeError(f"host_act asked for noise of shape {tuple(shape)}; the driver"
                               f" drew {row.shape}")
        return row.astype(dtype, copy=False)


class RaySampler(EpisodeCounters):
    """The sampler protocol of :class:`~dsact.sampling.vector.VectorSampler` (``collect``,
    ``restart``, ``env_steps``, ``pop_episode_returns``, ``state_dict``, ``close``) over N
    Ray actors. Starts a local Ray unless one is running or ``ray_address`` names one."""

    #: the envs live in the Ray actors: there is no env object here (``DSACT.get_env()``: None)
    env = None

    def __init__(self, config: Config, spec):
        """``spec``: the driver's EnvSpec of the env (the samplers build the same algorithm)."""
        ray = self.ray = _ray()
        rc = config.run
        self.num_envs, self.n = rc.num_envs, rc.num_samplers
        self.per_sampler = self.num_envs // self.n
        self._owns_ray = _connect(ray, rc.ray_address)
        evaluators = int(rc.evaluator == "ray")
        _check_cpus(ray, self.n + evaluators,
                    f"{self.n} samplers" + (" and the evaluator" if evaluators else ""), self.close)
        self._config, self._spec = config.to_dict(), spec.to_dict()
        self._seed = rc.seed
        placement = {"resources": {rc.sampler_resource: 1}} if rc.sampler_resource else {}
        self._actor_class = ray.remote(num_cpus=1, **placement)(SamplerWorker)
        self.restarts = [0] * self.n
        self._consecutive = [0] * self.n
        self.workers = [self._start(i, rc.seed) for i in range(self.n)]
        _started(ray, [w.pid.remote() for w in self.workers], self.close)
        self.env_steps = 0
        self._finished: list[float] = []

    def _start(self, i: int, seed: int):
        return self._actor_class.remote(self._config, self._spec, i * self.per_sampler,
                                        self.per_sampler, seed)

    def _replace(self, i: int, exc: BaseException) -> None:
        self.restarts[i] += 1
        self._consecutive[i] += 1
        if self._consecutive[i] > MAX_CONSECUTIVE_RESTARTS:
            raise SamplerFailedError(
                f"Ray sampler {i} died {self._consecutive[i]} times in a row (last: {exc});"
                " the run stops here: its checkpoints are kept, resume with dsact train --resume")
        try:
            self.ray.kill(self.workers[i])
        except Exception:  # already gone
            pass
        print(f"dsact: Ray sampler {i} died ({type(exc).__name__}); starting a new one"
              f" (replacement {self.restarts[i]})", file=sys.stderr, flush=True)
        self.workers[i] = self._start(i, self._seed + _RESTART_SEED_STRIDE * sum(self.restarts))

    def collect(self, steps_per_env: int, policy) -> dict:
        """Step every sampler's envs ``steps_per_env`` times with ``policy`` (a
        :class:`HostPolicy` or the warm-up's :class:`UniformPolicy`, whose random numbers are
        drawn here); the transitions in the local sampler's step-major order."""
        if isinstance(policy, UniformPolicy):
            tape, params = np.stack([policy.draw(self.num_envs) for _ in range(steps_per_env)]), None
        elif isinstance(policy, HostPolicy):
            tape = np.stack([policy.draw_noise(self.num_envs) for _ in range(steps_per_env)])
            params = self.ray.put(policy.params)
        else:
            raise ConfigError("the Ray sampler runs host policies only: train with --host-acting")
        m = self.per_sampler
        shares = [tape[:, i * m:(i + 1) * m] for i in range(self.n)]
        results = self._gather(lambda i: self.workers[i].collect.remote(
            steps_per_env, params, shares[i]))
        parts = []
        for out, finished in results:
            self._finished.extend(finished)
            parts.append(out)
        self.env_steps += steps_per_env * self.num_envs
        # sampler-major -> step-major: row t * num_envs + i is env i's step t
        return {k: np.concatenate(
            [p[k].reshape(steps_per_env, m, *p[k].shape[1:]) for p in parts], axis=1
        ).reshape(steps_per_env * self.num_envs, *parts[0][k].shape[1:]) for k in parts[0]}

    def _gather(self, call):
        """``call(i)`` on every sampler, waiting with ``ray.wait``; a sampler that died is
        replaced and called again."""
        ray = self.ray
        self._consecutive = [0] * self.n
        pending = {call(i): i for i in range(self.n)}
        results: list = [None] * self.n
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            i = pending.pop(ready[0])
            try:
                results[i] = ray.get(ready[0])
            except ray.exceptions.RayActorError as exc:
                self._replace(i, exc)
                pending[call(i)] = i
            except ray.exceptions.RayTaskError as exc:
                raise exc.as_instanceof_cause() from None  # the env's or policy's own error
        return results

    def node_ids(self) -> list[str]:
        """The Ray node of each sampler (hex), in order."""
        return self.ray.get([w.node_id.remote() for w in self.workers])

    def restart(self, seed: int) -> None:
        """Reset every env from ``seed + i`` (env i of the run), as the local sampler does."""
        self._seed = seed
        self._gather(lambda i: self.workers[i].restart.remote(seed))

    def close(self) -> None:
        for w in getattr(self, "workers", []):
            try:
                self.ray.kill(w)
            except Exception:
                pass
        self.workers = []
        if self._owns_ray and self.ray.is_initialized():
            self.ray.shutdown()


class AsyncRaySampler(RaySampler):
    """``--sampler ray-async``: the samplers of :class:`RaySampler` stepping continuously,
    the learner held to the replay ratio by :attr:`limiter` (see the module's docstring).
    The warm-up (and any :meth:`collect`) runs as in the exact mode; after it the trainer
    calls :meth:`exchange` once per iteration and :meth:`drain` before a checkpoint."""

    #: chunks queued per sampler: it starts the next as soon as it has returned one
    DEPTH = 2
    row_metric_names = ("policy_lag_mean", "policy_lag_max", "updates_per_env_step",
                        "sampler_restarts")

    def __init__(self, config: Config, spec):
        super().__init__(config, spec)
        rc = config.run
        self.steps_per_env = rc.samples_per_iteration // rc.num_envs
        self.chunk = self.steps_per_env * self.per_sampler  # env steps of one sampler's chunk
        self.limiter = RateLimiter(rc.updates_per_iteration, rc.samples_per_iteration,
                                   rc.ratio_tolerance)
        self._in_flight: dict = {}  # ObjectRef -> sampler index
        self._has = [-1] * self.n  # the actor version each sampler holds (or has been sent)
        self._weights: tuple[int, Any] | None = None  # (version, ObjectRef) last put
        self._lags: list[int] = []
        self.published = 0  # actors put in the object store

    # --- the loop's calls ------------------------------------------------------------------
    def exchange(self, version: int, actor, until=None) -> list[dict]:
        """Insert the chunks that are back and hand out new ones where the limiter allows
        (with the actor of ``version``, the learner's updates so far: ``actor()`` gives its
        numpy parameters and is called only when a sampler lacks that version); with
        ``until``, wait for chunks until ``until()`` holds. Returns the chunks' transitions."""
        out = self._take(version, timeout=0)
        self._hand_out(version, actor)
        while until is not None and not until():
            if not self._in_flight:  # cannot happen with tolerance >= 1 (rate_limiter)
                raise RuntimeError("the learner waits for env steps and no sampler has a chunk")
            out += self._take(version, timeout=None)
            self._hand_out(version, actor)
        return out

    def drain(self, version: int) -> list[dict]:
        """Wait for every chunk in flight and insert it (before a checkpoint: its buffer and
        counters then hold everything collected)."""
        out = []
        while self._in_flight:
            out += self._take(version, timeout=None)
        return out

    def pop_row_metrics(self) -> dict[str, float]:
        """The row's figures since the last call: policy lag (mean, max over the chunks
        inserted), updates per env step since the warm-up, sampler replacements so far."""
        lags, self._lags = self._lags, []
        return {"policy_lag_mean": float(np.mean(lags)) if lags else float("nan"),
                "policy_lag_max": float(max(lags)) if lags else float("nan"),
                "updates_per_env_step": self.limiter.measured_ratio(),
                "sampler_restarts": float(sum(self.restarts))}

    # --- the parts ---------------------------------------------------------------------------
    def _hand_out(self, version: int, actor) -> None:
        """Give each sampler chunks up to DEPTH queued, while the limiter allows them."""
        queued = [0] * self.n
        for i in self._in_flight.values():
            queued[i] += 1
        for i in range(self.n):
            while queued[i] < self.DEPTH and self.limiter.can_insert(
                    self.chunk, len(self._in_flight) * self.chunk):
                params = None
                if self._has[i] < version:
                    if self._weights is None or self._weights[0] < version:
                        self._weights = (version, self.ray.put(actor()))
                        self.published += 1
                    params, self._has[i] = self._weights[1], version
                ref = self.workers[i].run.remote(self.steps_per_env, version, params)
                self._in_flight[ref] = i
                queued[i] += 1

    def _take(self, version: int, timeout: float | None) -> list[dict]:
        """The chunks back within ``timeout`` seconds (None: at least one, waiting for it)."""
        ray = self.ray
        if not self._in_flight:
            return []
        refs = list(self._in_flight)
        ready, _ = ray.wait(refs, num_returns=len(refs) if timeout == 0 else 1, timeout=timeout)
        if timeout is None:  # one is back: take the others that are, too
            ready = ray.wait(refs, num_returns=len(refs), timeout=0)[0] or ready
        out = []
        for ref in ready:
            i = self._in_flight.pop(ref, None)
            if i is None:  # its sampler died and took it along (see _lost)
                continue
            try:
                transitions, finished, used = ray.get(ref)
            except ray.exceptions.RayActorError as exc:
                self._lost(i, exc)
                continue
            except ray.exceptions.RayTaskError as exc:
                raise exc.as_instanceof_cause() from None  # the env's or policy's own error
            self._consecutive[i] = 0
            self._finished.extend(finished)
            self.env_steps += self.chunk
            self.limiter.insert(self.chunk)
            self._lags.append(version - used)
            out.append(transitions)
        return out

    def _lost(self, i: int, exc: BaseException) -> None:
        """Sampler i died: its other chunks are lost with it (they were never inserted, so
        the limiter's count is untouched); a new actor takes its place."""
        for ref in [r for r, j in self._in_flight.items() if j == i]:
            del self._in_flight[ref]
        self._replace(i, exc)  # its first chunk waits in the new actor's queue while it starts
        self._has[i] = -1

    def restart(self, seed: int) -> None:
        if self._in_flight:
            raise RuntimeError("restart() with chunks in flight: drain() first")
        super().restart(seed)

    def state_dict(self) -> dict:
        return {**super().state_dict(), **self.limiter.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.limiter.load_state_dict(state)


class EvalWorker(_Worker):
    """The Ray evaluator's actor class: the run's evaluator (same envs, start states and step
    limit) and the algorithm's jitted deterministic policy. Plain Python; see RayEvaluator."""

    def __init__(self, config: dict, spec: dict):
        import jax

        from ..envs import EnvSpec, make_run_env
        from ..evaluate import make_evaluator

        cfg, spec = config_from_dict(config), EnvSpec.from_dict(spec)
        rc = cfg.run
        self.algo = registry.algorithm_for_run(cfg, spec)
        self.act = self.algo.make_act_fn(deterministic=True)
        self.key = jax.random.split(jax.random.PRNGKey(rc.seed))[1]  # the driver's act_key
        self.evaluator = make_evaluator(
            rc, [lambda: make_run_env(rc) for _ in range(rc.eval_episodes)])

    def run(self, actor_params: Any, index: int):
        """Returns (returns, episodes cut at the step limit, the step limit)."""
        import jax

        params = jax.device_put(actor_params)
        returns = self.evaluator.run(lambda obs: self.act(params, obs, self.key, 0), index=index)
        return returns, self.evaluator.cut_episodes, self.evaluator.max_steps


class RayEvaluator:
    """Evaluations on one Ray actor (``--evaluator ray``), queued in order: :meth:`submit`
    sends one and returns at once; :meth:`finished` hands back those done, oldest first (all
    of them with ``wait``). Each comes back as ``(payload, returns, cut_episodes, max_steps)``
    with the ``payload`` given to :meth:`submit`."""

    def __init__(self, config: Config, spec):
        ray = self.ray = _ray()
        rc = config.run
        self._owns_ray = _connect(ray, rc.ray_address)
        if rc.sampler == "local":  # a Ray sampler counted the evaluator's CPU with its own
            _check_cpus(ray, 1, "the evaluator", self.close)
        self._args = (config.to_dict(), spec.to_dict())
        self._actor_class = ray.remote(num_cpus=1)(EvalWorker)
        self.worker = self._actor_class.remote(*self._args)
        _started(ray, [self.worker.pid.remote()], self.close)
        self.restarts = 0
        self._queue: list[list] = []  # [ref, params, index, payload], oldest first

    def submit(self, actor_params: Any, index: int, payload: Any) -> None:
        params = self.ray.put(actor_params)
        self._queue.append([self.worker.run.remote(params, index), params, index, payload])

    def __len__(self) -> int:
        return len(self._queue)

    def finished(self, wait: bool = False) -> list[tuple]:
        ray, out, deaths = self.ray, [], 0
        while self._queue:
            ref, _, _, payload = self._queue[0]
            if not wait and not ray.wait([ref], timeout=0)[0]:
                break
            try:
                returns, cut, limit = ray.get(ref)
            except ray.exceptions.RayActorError as exc:
                deaths += 1
                self._replace(exc, deaths)
                continue
            except ray.exceptions.RayTaskError as exc:
                raise exc.as_instanceof_cause() from None  # the env's or policy's own error
            self._queue.pop(0)
            deaths = 0
            out.append((payload, returns, cut, limit))
        return out

    def _replace(self, exc: BaseException, deaths: int) -> None:
        """A new worker; every queued evaluation is sent to it again."""
        if deaths > MAX_CONSECUTIVE_RESTARTS:
            raise SamplerFailedError(
                f"the Ray evaluator died {deaths} times in a row (last: {exc}); the run stops"
                " here: its checkpoints are kept, resume with dsact train --resume")
        self.restarts += 1
        try:
            self.ray.kill(self.worker)
        except Exception:  # already gone
            pass
        print(f"dsact: the Ray evaluator died ({type(exc).__name__}); starting a new one"
              f" (replacement {self.restarts})", file=sys.stderr, flush=True)
        self.worker = self._actor_class.remote(*self._args)
        for entry in self._queue:
            entry[0] = self.worker.run.remote(entry[1], entry[2])

    def close(self) -> None:
        worker, self.worker, self._queue = getattr(self, "worker", None), None, []
        if worker is not None:
            try:
                self.ray.kill(worker)
            except Exception:
                pass
        if self._owns_ray and self.ray.is_initialized():
            self.ray.shutdown()
