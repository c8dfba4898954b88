"""How close the whole trainer comes to what its parts allow.

    python benchmarks/pipeline.py --env Humanoid-v4 [--protocol paper|sample-efficient]
                                  [--algo dsac-t] [--seconds 20] [--rounds 5] [--json]
                                  [--env-backend gymnasium|envpool] [--batch-size B]
                                  [--sampler ray --num-samplers N]

(``--env CarRacing``: pixels, the frame-once buffer and the task's 8 samples per iteration.)

Measures in one run, in ``rounds`` interleaved rounds (each part ``seconds / rounds`` per
round, one part after the other), so that a machine whose speed drifts over minutes moves
all three parts alike instead of whichever happened to run in a slow minute:

* ``learner_it_s``: the update alone at the env's shapes, called as the trainer calls it
  (donated state, phase from the host; ``updates_per_iteration`` updates per iteration);
* ``sampler_it_s``: the sampling side alone: ``samples_per_iteration`` env steps with the numpy
  host policy (as the trainer acts), into the replay buffer;
* ``trainer_it_s``: the trainer's own loop after its warm-up (no evaluation, no checkpoint);

With ``--sampler ray`` the trainer samples on N Ray actors (``num_envs`` = N, so each steps
one env), and ``ray_sampler_it_s`` is the sampling side alone through them (parameters put in
the object store, N calls, transitions back), measured after the rounds; ``ray_overhead_ms``
= its time per iteration minus the local sampler's (same num_envs).

And, from the CPU time each part used (``time.process_time``, all threads), the **packing
bound** = cores / (core-seconds per iteration of the update + of sampling): the rate if the two
shared the cores perfectly, and the trainer's fraction of it. Each round gives its own bound
and fraction; the figures reported are medians over the rounds (``fraction_of_bound``: the
median of the rounds' fractions, ``fraction_of_bound_range``: their [min, max]; ``per_round``
has each round's figures). ``steal_fraction``: the share of the machine's CPU time the
hypervisor took during a round (``/proc/stat``; a virtual machine's cores are not all its
own, and CPU time not given cannot be packed: a bound that counts full cores is then too
high), median over rounds. With ``--json``, one JSON line with those keys (and env steps/s
for each).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402

from dsact import registry  # noqa: E402
from dsact.bench import machine  # noqa: E402
from dsact.algos import Batch  # noqa: E402
from dsact.bench import cpu_ticks, steal_fraction  # noqa: E402
from dsact.config import build_config  # noqa: E402
from dsact.envs import env_spec, make_env  # noqa: E402
from dsact.sampling.replay import FrameReplayBuffer, ReplayBuffer  # noqa: E402
from dsact.sampling.vector import HostPolicy, VectorSampler  # noqa: E402
from dsact.training.lifecycle import start_run  # noqa: E402


def _timed(fn, seconds: float, unit: int = 1, warm: int = 4) -> tuple[float, float]:
    """(calls per wall second, CPU seconds per call) of ``fn`` over about ``seconds``, after
    ``warm`` calls (each position of the policy-delay cycle compiles its own program)."""
    for _ in range(warm):
        fn()
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        for _ in range(unit):
            fn()
        n += unit
    jax.effects_barrier()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return n / wall, cpu / n


def measure(env_id: str, protocol: str, algo: str, seconds: float, backend: str = "gymnasium",
            batch_size: int | None = None, sampler: str = "local", num_samplers: int = 1,
            rounds: int = 5) -> dict:
    if rounds < 1:
        raise ValueError(f"rounds must be at least 1; got {rounds}")
    extra = {} if batch_size is None else {"batch_size": batch_size}
    ray_kw = {"sampler": "ray", "num_samplers": num_samplers} if sampler == "ray" else {}
    if ray_kw:
        extra.update(num_envs=num_samplers)
    cfg = build_config(env_id=env_id, algo=algo, protocol=protocol, env_backend=backend, **extra)
    rc = cfg.run
    env_id = rc.env_id  # a task name (CarRacing) resolved
    probe = make_env(env_id, backend)
    spec = env_spec(env_id, probe.observation_space, probe.action_space)
    probe.close()
    image = len(spec.obs_shape) == 3
    learner = registry.make_algorithm(algo, cfg.algo, spec.obs_shape if image else spec.obs_dim,
                                      spec.act_low, spec.act_high)
    rng = np.random.default_rng(0)
    k, b = rc.updates_per_iteration, rc.batch_size

    def observations(shape):
        if image:
            return rng.integers(0, 256, shape + (b, *spec.obs_shape), dtype=np.uint8)
        return rng.normal(size=shape + (b, spec.obs_dim)).astype(np.float32)

    def batch(shape=()):
        return Batch(observations(shape), *(np.asarray(x, np.float32) for x in (
            rng.uniform(-1, 1, shape + (b, spec.act_dim)), rng.normal(size=shape + (b,)))),
            observations(shape), np.asarray(rng.uniform(size=shape + (b,)) < 0.01, np.float32))

    one, many = batch(), batch((k,))
    state = {"s": learner.init(jax.random.PRNGKey(0)), "n": 0}

    def update():
        if k == 1:
            state["s"], m = learner.step(state["s"], one, donate=True, phase=state["n"])
        else:
            state["s"], m = learner.multi_step(state["s"], many, donate=True)
        state["n"] += k
        jax.block_until_ready(state["s"])

    local = VectorSampler([lambda: make_env(env_id, backend) for _ in range(rc.num_envs)], 0,
                            env_id, obs_shape=spec.obs_shape)
    obs_dtype = np.uint8 if image else np.float32
    fields = {"obs": (spec.obs_shape, obs_dtype), "action": ((spec.act_dim,), np.float32),
              "reward": ((), np.float32), "next_obs": (spec.obs_shape, obs_dtype),
              "terminated": ((), np.float32)}
    buffer = (FrameReplayBuffer(200_000, fields, stride=rc.num_envs) if image
              else ReplayBuffer(200_000, fields))
    policy = HostPolicy(learner.host_act, jax.device_get(state["s"].actor),
                        np.random.default_rng(1), spec.act_dim)
    steps = rc.samples_per_iteration // rc.num_envs
    sample = lambda: buffer.add(local.collect(steps, policy))  # noqa: E731

    per = seconds / rounds
    steal: list[float | None] = []
    parts: dict[str, list[float]] = {name: [] for name in ("learner", "update_cpu", "sampler",
                                                             "sample_cpu", "trainer")}
    with tempfile.TemporaryDirectory() as d:
        tcfg = build_config(env_id=env_id, algo=algo, protocol=protocol, warmup=2_000,
                            iterations=10**9, eval_every=10**9, checkpoint_every=0,
                            progress=False, tensorboard=False, buffer_size=200_000,
                            env_backend=backend, **extra, **ray_kw)
        trainer = start_run(tcfg, Path(d) / "run")
        for r in range(rounds):
            ticks = cpu_ticks()
            # the first round warms up: each position of the policy-delay cycle compiles its
            # own program, and the trainer's first 20 iterations include those compilations
            for name, fn in (("learner", update), ("sampler", sample)):
                rate, cpu = _timed(fn, per, warm=4 if r == 0 else 0)
                parts[name].append(rate)
                parts["update_cpu" if name == "learner" else "sample_cpu"].append(cpu)
            parts["trainer"].append(_trainer_rate(trainer, per, skip=20 if r == 0 else 2))
            steal.append(steal_fraction(ticks, cpu_ticks()))
        trainer.close()
    local.close()
    ray_part = {}
    if ray_kw:
        import ray

        from dsact.sampling.ray_samplers import RaySampler

        if not ray.is_initialized():  # one local Ray for both Ray parts
            ray.init(include_dashboard=False, logging_level="warning")
        rcfg = build_config(env_id=env_id, algo=algo, protocol=protocol, env_backend=backend,
                            **extra, **ray_kw)
        remote = RaySampler(rcfg, spec)
        ray_it_s, _ = _timed(lambda: buffer.add(remote.collect(steps, policy)), seconds)
        remote.close()
        ray_part = {"sampler": "ray", "num_samplers": num_samplers,
                    "ray_sampler_it_s": round(ray_it_s, 2),
                    "ray_overhead_ms": round(1e3 * (1 / ray_it_s
                                                    - 1 / statistics.median(parts["sampler"])), 3)}

    cores = len(os.sched_getaffinity(0))
    bounds = [cores / (u + c) for u, c in zip(parts["update_cpu"], parts["sample_cpu"])]
    fractions = [t / b for t, b in zip(parts["trainer"], bounds)]
    med = {k: statistics.median(v) for k, v in parts.items()}
    bound, trainer_it_s = statistics.median(bounds), med["trainer"]
    spi = rc.samples_per_iteration
    return {"env_id": env_id, "protocol": protocol, "algo": algo, "cores": cores,
            "env_backend": backend, "batch_size": b, "num_envs": rc.num_envs, **ray_part,
            "rounds": rounds, "seconds_per_part_per_round": round(per, 3),
            "learner_it_s": round(med["learner"], 2), "sampler_it_s": round(med["sampler"], 2),
            "trainer_it_s": round(trainer_it_s, 2),
            "update_core_ms": round(med["update_cpu"] * 1e3, 3),
            "sampling_core_ms": round(med["sample_cpu"] * 1e3, 3),
            "packing_bound_it_s": round(bound, 2),
            "fraction_of_bound": round(statistics.median(fractions), 3),
            "fraction_of_bound_range": [round(min(fractions), 3), round(max(fractions), 3)],
            "trainer_env_steps_s": round(trainer_it_s * spi, 1),
            "bound_env_steps_s": round(bound * spi, 1),
            "per_round": {"learner_it_s": _rounded(parts["learner"]),
                          "sampler_it_s": _rounded(parts["sampler"]),
                          "trainer_it_s": _rounded(parts["trainer"]),
                          "update_core_ms": _rounded(parts["update_cpu"], 1e3),
                          "sampling_core_ms": _rounded(parts["sample_cpu"], 1e3),
                          "packing_bound_it_s": _rounded(bounds),
                          "fraction_of_bound": _rounded(fractions),
                          "steal_fraction": steal},
            "steal_fraction": (None if None in steal else round(statistics.median(steal), 3)),
            "machine": machine(), "jax": jax.__version__}


def _rounded(values, scale: float = 1.0) -> list[float]:
    return [round(v * scale, 4) for v in values]


def _trainer_rate(trainer, seconds: float, skip: int) -> float:
    """Iterations per second of ``trainer``'s own loop over about ``seconds``, timed from
    this call's ``skip``-th iteration (the first call's first iterations compile)."""
    marks = {"seen": 0}

    def callback(info):
        marks["seen"] += 1
        now = time.perf_counter()
        if marks["seen"] == skip:
            marks.update(i0=info["iteration"], t0=now)
        elif marks["seen"] > skip and now - marks["t0"] >= seconds:
            marks.update(n=info["iteration"] - marks["i0"], t1=now)
            return False
        return None
    trainer.run(10**9, callback)
    return marks["n"] / (marks["t1"] - marks["t0"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="Humanoid-v4")
    p.add_argument("--protocol", default="paper", choices=("paper", "sample-efficient"))
    p.add_argument("--algo", default="dsac-t")
    p.add_argument("--seconds", type=float, default=20.0,
                   help="time per part in all (split over the rounds)")
    p.add_argument("--rounds", type=int, default=5,
                   help="interleaved rounds of learner, sampler, trainer (medians reported)")
    p.add_argument("--env-backend", default="gymnasium", choices=("gymnasium", "envpool"))
    p.add_argument("--batch-size", type=int, default=None, help="default: the protocol's")
    p.add_argument("--sampler", default="local", choices=("local", "ray"))
    p.add_argument("--num-samplers", type=int, default=1, help="Ray samplers (--sampler ray)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if args.rounds < 1 or args.seconds <= 0:
        p.error(f"--rounds must be at least 1 and --seconds positive; got {args.rounds},"
                f" {args.seconds}")
    res = measure(args.env, args.protocol, args.algo, args.seconds, args.env_backend,
                  args.batch_size, args.sampler, args.num_samplers, args.rounds)
    if args.json:
        print(json.dumps(res), flush=True)
    else:
        print(f"{res['algo']} on {res['env_id']} ({res['protocol']}, {res['env_backend']},"
              f" batch {res['batch_size']}, {res['cores']} cores):"
              f" learner {res['learner_it_s']} it/s ({res['update_core_ms']} core-ms/it), sampler"
              f" {res['sampler_it_s']} it/s ({res['sampling_core_ms']} core-ms/it), trainer"
              f" {res['trainer_it_s']} it/s; packing bound {res['packing_bound_it_s']} it/s;"
              f" fraction {res['fraction_of_bound']} (median of {res['rounds']} rounds,"
              f" range {res['fraction_of_bound_range']}); CPU stolen by the hypervisor"
              f" {res['steal_fraction']}"
              + (f"; Ray sampler ({res['num_samplers']}) {res['ray_sampler_it_s']} it/s, overhead"
                 f" {res['ray_overhead_ms']} ms/it" if "ray_sampler_it_s" in res else ""),
              flush=True)


if __name__ == "__main__":
    main()
