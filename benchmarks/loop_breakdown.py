"""Where one env step's time goes at one update per env step: dsact's loop, SBX's SAC and
SB3's SAC side by side, in interleaved rounds.

    pip install -e '.[bench]'
    python benchmarks/loop_breakdown.py --envs Pendulum-v1 HalfCheetah-v5 --rounds 4 --steps 500

Runs, each in its own worker process (PyTorch's idle threads and JAX's never share a process)
continued round after round, one at a time (so a machine that drifts over minutes affects all
alike): ``dsact-se`` (DSAC-T, the ``sample-efficient`` preset with its own 3 x 256 GELU
networks), ``dsact-se-256relu`` (the same with 2 x 256 ReLU, the peers' default),
``dsact-fast`` (the ``fast`` preset: CrossQ's critic, batch renormalisation, no target
networks), ``sbx-sac`` and ``sb3-sac`` (their libraries' defaults: 2 x 256 ReLU, one update per
env step, learning starts 100) and ``sbx-crossq-256`` (SBX's CrossQ with a [256, 256] critic,
as ``benchmarks/peers.py`` builds it: ``fast``'s like-for-like peer). Each run first does
``--warmup-steps`` untimed env steps (start-up, compiling and the warm-up cancel, as the time
of 3,000 minus 1,000 steps would); then each round times ``--steps`` env steps from inside the loop (a callback marks the first and last), and the named
parts of the loop by wrappers around the functions that do them:

* dsact: ``env step`` (the gymnasium env's step), ``acting`` (the numpy policy on the host),
  ``buffer add``, ``minibatch`` (sampling it), ``update dispatch`` (the jitted update's call,
  which returns before the update is done), ``update wait`` (fetching the new actor to the
  host: waiting for the update to finish), ``hooks`` (counting, evaluation due-checks,
  progress);
* SBX / SB3 (SB3's ``learn`` loop): ``env step``, ``acting`` (``_sample_action``), ``buffer
  add``, ``minibatch``, ``update`` (``train`` less its minibatch: SBX's jitted step and its
  ``.item()`` logging wait for it, so dispatch and compute are not apart).

``other`` is the round's time not in a named part; ``covered`` (named / measured) checks the
wrappers account for the loop. Prints a table per env (medians over rounds, ms per env step)
and the env steps per second with their ratios to ``--reference`` (``sbx-sac`` unless named)
measured in the same rounds;
then the update against the roofline: its dense-layer GFLOP per update (from the networks'
shapes), the GFLOP/s it reached as a fraction of the matmul peak measured in the same run, and
the env steps/s the loop would reach with the update at that peak -- the ceiling no loop
engineering passes at these networks. ``--json`` writes every round.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from dsact.bench import cpu_ticks, flops_per_iteration, machine, matmul_peak_gflops, steal_fraction

RUNS = ("dsact-se", "dsact-se-256relu", "dsact-fast", "sbx-sac", "sbx-crossq-256", "sb3-sac")
PARTS = ("env step", "acting", "buffer add", "minibatch", "update dispatch", "update wait",
         "update", "hooks")
REFERENCE = "sbx-sac"  # the default; --reference names another
RELU_256 = dict(hidden_sizes=(256, 256), activation="relu")  # the peers' default networks
#: dsact's runs: (protocol, network settings over the preset's)
DSACT_RUNS = {"dsact-se": ("sample-efficient", {}),
              "dsact-se-256relu": ("sample-efficient", RELU_256), "dsact-fast": ("fast", {})}


class Timers:
    """Named wall-time totals of wrapped functions, counted only while :attr:`on`."""

    def __init__(self):
        self.total: dict[str, float] = defaultdict(float)
        self.on = False

    def wrap(self, name: str, fn):
        def timed(*args, **kwargs):
            if not self.on:
                return fn(*args, **kwargs)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.total[name] += time.perf_counter() - t0
        return timed

    def reset(self) -> None:
        self.total = defaultdict(float)


class Window:
    """Marks a round inside the loop: from the callback of its first env step to that of its
    ``steps``-th (start-up outside the loop is not counted)."""

    def __init__(self, timers: Timers, steps: int):
        self.timers, self.steps, self.seen, self.t0, self.wall = timers, steps, 0, 0.0, 0.0

    def tick(self) -> bool:
        """Call once per env step; False when the round is over."""
        self.seen += 1
        if self.seen == 1:
            self.timers.reset()
            self.timers.on, self.t0 = True, time.perf_counter()
            return True
        if self.seen > self.steps:
            self.wall = time.perf_counter() - self.t0
            self.timers.on = False
            return False
        return True


class DsactRun:
    def __init__(self, name: str, env_id: str, seed: int):
        from dsact.sampling import vector as sampling
        from dsact.config import build_config
        from dsact.training.lifecycle import start_run

        protocol, nets = DSACT_RUNS[name]
        cfg = build_config(env_id=env_id, protocol=protocol, seed=seed,
                           iterations=10**9, eval_every=10**9, checkpoint_every=0,
                           progress=False, tensorboard=False, **nets)
        self._dir = tempfile.TemporaryDirectory()
        self.trainer = t = start_run(cfg, Path(self._dir.name) / "run")
        self.timers = T = Timers()
        env = t.sampler.env
        env.step = T.wrap("env step", env.step)
        sampling.HostPolicy.__call__ = T.wrap("acting", sampling.HostPolicy.__call__)
        t.buffer.add = T.wrap("buffer add", t.buffer.add)
        t._minibatch = T.wrap("minibatch", t._minibatch)
        t.algo.step = T.wrap("update dispatch", t.algo.step)
        t._policy = T.wrap("update wait", t._policy)
        t._after_iteration = T.wrap("hooks", t._after_iteration)

    def steps(self, n: int) -> float:
        window = Window(self.timers, n)
        self.trainer.run(10**9, lambda info: window.tick())
        return window.wall

    def close(self):
        self.trainer.close()
        self._dir.cleanup()


class PeerRun:
    def __init__(self, name: str, env_id: str, seed: int):
        import gymnasium as gym
        from stable_baselines3.common.callbacks import BaseCallback

        # the peers exactly as benchmarks/peers.py builds them (this script's folder is on
        # the path of the worker processes, where peers run)
        from peers import peer_model

        self.model = m = peer_model(name, gym.make(env_id), seed)
        self.timers = T = Timers()
        env = m.env.envs[0]
        env.step = T.wrap("env step", env.step)
        m._sample_action = T.wrap("acting", m._sample_action)
        m.replay_buffer.add = T.wrap("buffer add", m.replay_buffer.add)
        m.replay_buffer.sample = T.wrap("minibatch", m.replay_buffer.sample)
        m.train = T.wrap("train", m.train)
        outer = self

        class Tick(BaseCallback):
            def _on_step(self) -> bool:
                return outer.window.tick()
        self._callback = Tick

    def steps(self, n: int) -> float:
        self.window = Window(self.timers, n)
        self.model.learn(total_timesteps=10**9, callback=self._callback(),
                         reset_num_timesteps=False)
        parts = self.timers.total
        parts["update"] = parts.pop("train", 0.0) - parts.get("minibatch", 0.0)
        return self.window.wall

    def close(self):
        pass


def make_run(name: str, env_id: str, seed: int):
    if name in DSACT_RUNS:
        return DsactRun(name, env_id, seed)
    return PeerRun(name, env_id, seed)


class Worker:
    """One run in a child process (this script with ``--worker``): built and warmed up at
    start, then ``steps(n)`` runs n more env steps there and returns the round's figures."""

    def __init__(self, name: str, env_id: str, seed: int, warmup_steps: int):
        self.name = name
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--worker", name, "--envs", env_id, "--seed", str(seed),
             "--warmup-steps", str(warmup_steps)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self._reply()  # "ready"

    def _reply(self):
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"the {self.name} worker ended (exit {self.proc.wait()})")
        return json.loads(line)

    def steps(self, n: int) -> dict:
        self.proc.stdin.write(f"{n}\n")
        self.proc.stdin.flush()
        return self._reply()

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def serve(name: str, env_id: str, seed: int, warmup_steps: int) -> None:
    """The worker's side: build, warm up, then answer each line ``n`` of stdin with the
    round's ``{"wall_s", "steps", "parts_s"}`` on stdout."""
    out = sys.stdout
    sys.stdout = sys.stderr  # the libraries' prints (from the start) must not mix with the replies
    run = make_run(name, env_id, seed)
    run.steps(warmup_steps)
    print(json.dumps("ready"), file=out, flush=True)
    for line in sys.stdin:
        wall = run.steps(int(line))
        print(json.dumps({"wall_s": wall, "steps": int(line), "parts_s": dict(run.timers.total)}),
              file=out, flush=True)
    run.close()


def update_gflop(name: str, env_id: str) -> float:
    """Dense-layer GFLOP of one update of ``name`` (:func:`dsact.bench.flops_per_iteration`
    from its networks' shapes, minibatch 256): DSAC-T's with the preset's networks or 2 x 256
    ReLU or ``fast``'s; SBX's and SB3's SAC and SBX's CrossQ-256 as dsact's SAC at their
    defaults (2 x 256 ReLU, twin critics, the actor every update, CrossQ's every third;
    CrossQ's joint pass over s and s' costs what a critic and a target critic forward do)."""
    import gymnasium as gym
    from dsact.config import build_config

    space = gym.make(env_id)
    obs_dim, act_dim = int(np.prod(space.observation_space.shape)), int(space.action_space.shape[0])
    algo = "dsac-t" if name in DSACT_RUNS else "sac"
    protocol, nets = DSACT_RUNS.get(name, ("sample-efficient", RELU_256))
    if name == "sbx-crossq-256":
        nets = dict(nets, policy_delay=3)  # CrossQ's actor steps every third update, as fast's
    cfg = build_config(algo=algo, env_id=env_id, protocol=protocol, **nets)
    return flops_per_iteration(cfg.algo, obs_dim, act_dim, cfg.run.batch_size,
                               algo)["per_iteration"] / 1e9


def measure(env_id: str, runs, rounds: int, steps: int, warmup_steps: int, seed: int) -> dict:
    """Every round's wall time and parts per run; steal_fraction per round; each run's update
    GFLOP and the matmul peak, measured here between the warm-ups and the rounds."""
    workers = [Worker(name, env_id, seed, warmup_steps) for name in runs]
    out = {name: [] for name in runs}
    stolen = []
    gflop = {name: update_gflop(name, env_id) for name in runs}
    peak = matmul_peak_gflops()
    try:
        for _ in range(rounds):
            ticks = cpu_ticks()
            for w in workers:
                out[w.name].append(w.steps(steps))
            stolen.append(steal_fraction(ticks, cpu_ticks()))
    finally:
        for w in workers:
            w.close()
    return {"env": env_id, "rounds": out, "steal_fraction": stolen, "update_gflop": gflop,
            "matmul_peak_gflops": peak}


def update_ms(rnd: dict) -> float:
    """The update's ms per env step in a round: dsact's dispatch plus its wait (the update
    starts computing during the dispatch), the peers' ``update``."""
    parts = rnd["parts_s"]
    total = sum(parts.get(k, 0.0) for k in ("update", "update dispatch", "update wait"))
    return 1e3 * total / rnd["steps"]


def roofline(result: dict, goal: float = 1.5, reference: str = REFERENCE) -> list[str]:
    """Whether the update's arithmetic leaves room for a faster loop: per run, the update's
    ms per env step (median over rounds), its GFLOP, the GFLOP/s it reached as a fraction of
    the matmul peak, and the env steps/s the loop would reach if the update ran at that peak
    (the rest of the step unchanged); then what ``goal`` x the reference's env steps/s would
    need."""
    peak, rounds = result["matmul_peak_gflops"], result["rounds"]
    lines = [f"| run | update ms per env step | GFLOP per update | update GFLOP/s | of the"
             f" {peak:.0f} GFLOP/s matmul peak | env steps/s with the update at the peak |",
             "|---|---|---|---|---|---|"]
    for name, rs in rounds.items():
        gflop = result["update_gflop"][name]
        upd = float(np.median([update_ms(x) for x in rs]))
        rest = float(np.median([1e3 * x["wall_s"] / x["steps"] - update_ms(x) for x in rs]))
        at_peak = 1e3 / (rest + 1e3 * gflop / peak)
        lines.append(f"| {name} | {upd:.2f} | {gflop:.3f} | {gflop / upd * 1e3:.1f} |"
                     f" {gflop / upd * 1e3 / peak:.2f} | {at_peak:.1f} |")
    ref = rounds.get(reference)
    if ref:
        rate = float(np.median([x["steps"] / x["wall_s"] for x in ref]))
        lines += ["", f"{goal:g}x {reference}'s {rate:.1f} env steps/s is {1e3 / (goal * rate):.2f}"
                      f" ms per env step in all."]
    return lines


def summarise(result: dict, reference: str = REFERENCE) -> list[str]:
    """The table: per run, median over rounds of each part in ms per env step, other,
    covered, env steps/s and its ratio to the reference (per round, then the median)."""
    rounds = result["rounds"]
    found = {k for r in rounds.values() for x in r for k in x["parts_s"]}
    names = [k for k in PARTS if k in found] + sorted(found - set(PARTS))
    lines = [f"| run | {' | '.join(names)} | other | ms per env step | covered"
             f" | env steps/s | vs {reference} |", "|" + "---|" * (len(names) + 6)]
    ref = rounds.get(reference)
    for name, rs in rounds.items():
        per = lambda x, k: 1e3 * x["parts_s"].get(k, 0.0) / x["steps"]  # noqa: E731
        cells = [f"{np.median([per(x, k) for x in rs]):.2f}" for k in names]
        total = [1e3 * x["wall_s"] / x["steps"] for x in rs]
        named = [sum(per(x, k) for k in names) for x in rs]
        other = np.median([t - n for t, n in zip(total, named)])
        covered = np.median([n / t for t, n in zip(total, named)])
        rate = [x["steps"] / x["wall_s"] for x in rs]
        ratio = ("--" if ref is None or name == reference else
                 f"{np.median([a / (b['steps'] / b['wall_s']) for a, b in zip(rate, ref)]):.2f}")
        lines.append(f"| {name} | {' | '.join(cells)} | {other:.2f} | {np.median(total):.2f} |"
                     f" {covered:.2f} | {np.median(rate):.1f} | {ratio} |")
    stolen = [s for s in result["steal_fraction"] if s is not None]
    if stolen:
        lines.append("")
        lines.append(f"steal_fraction per round: {', '.join(f'{s:.3f}' for s in stolen)}")
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=["Pendulum-v1", "HalfCheetah-v5"],
                   help="gymnasium env ids, each timed in turn")
    p.add_argument("--runs", nargs="+", default=list(RUNS), choices=RUNS,
                   help="the training loops timed: dsact's protocols and SBX's / SB3's SAC")
    p.add_argument("--rounds", type=int, default=4,
                   help="rounds of every run, interleaved (medians over them are reported)")
    p.add_argument("--steps", type=int, default=500, help="timed env steps per run and round")
    p.add_argument("--warmup-steps", type=int, default=1000,
                   help="untimed env steps per run before the rounds")
    p.add_argument("--seed", type=int, default=1, help="seed of every run")
    p.add_argument("--reference", choices=RUNS, default=REFERENCE,
                   help="the run the env steps/s ratios compare each run with")
    p.add_argument("--json", type=Path, default=None, help="also write every round here")
    p.add_argument("--worker", choices=RUNS, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        return serve(args.worker, args.envs[0], args.seed, args.warmup_steps)
    import importlib.util
    for package, module, prefix in (("sbx-rl", "sbx", "sbx-"),
                                    ("stable-baselines3", "stable_baselines3", "sb")):
        needed = [r for r in args.runs if r.startswith(prefix)]
        if needed and importlib.util.find_spec(module) is None:
            p.error(f"{package} is not installed (for {', '.join(needed)}): pip install -e"
                    " '.[bench]', or leave them out of --runs")
    if args.rounds < 1 or args.steps < 10 or args.warmup_steps < 300:
        p.error("--rounds must be >= 1, --steps >= 10 and --warmup-steps >= 300 (past the"
                " warm-ups, so every timed step updates)")
    print(f"machine: {machine()}")
    results = []
    for env_id in args.envs:
        res = measure(env_id, args.runs, args.rounds, args.steps, args.warmup_steps, args.seed)
        results.append(res)
        print(f"\n{env_id} ({args.rounds} rounds of {args.steps} env steps per run; medians,"
              " ms per env step):")
        print("\n".join(summarise(res, args.reference)))
        print("\nThe update against the matmul peak (dense-layer FLOPs; elementwise work, Adam and"
              " Polyak not counted):")
        print("\n".join(roofline(res, reference=args.reference)))
    if args.json:
        args.json.write_text(json.dumps({"machine": machine(), "results": results}, indent=1,
                                        default=lambda x: None if isinstance(x, float)
                                        and math.isnan(x) else x))


if __name__ == "__main__":
    main()
