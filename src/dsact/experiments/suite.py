"""Experiments of the paper's Section "Experiments", and the sweep runner.

An :class:`Experiment` is a grid of runs (tasks x algos x seeds x reward scales) plus the run
settings it needs. ``run_sweep`` runs every grid point as an independent ``dsact train``
process, ``jobs`` at a time, into ``OUT/runs/<task>__<algo>__s<seed>[__rs<scale>]``, each a
normal run directory. The sweep is restartable: a run whose progress.csv already reaches its
iteration target (with its final policy written) is skipped; an unfinished run with a
checkpoint is resumed with ``dsact train --resume``; an unfinished run without one is started
again (``dsact train --overwrite``, which removes only a run's own files), and a directory
whose content that would lose (a finished run whose checkpoints were deleted, a user's files)
is refused unless ``--overwrite`` (:func:`check_partial_runs`), so no run is counted twice or
lost.
``OUT/sweep.json`` records the experiment and the grid.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .. import registry
from ..runs import serialization
from ..config import ConfigError, task_overrides
from ..envs.tasks import DISCRETE_TASKS, TASKS, resolve_task
from .metrics import load_run

PAPER_SEEDS = (12345, 22345, 32345, 42345, 52345)
PAPER_ITERATIONS = 1_500_000


@dataclass(frozen=True)
class Experiment:
    name: str
    what: str                           # the table / figure it reproduces
    tasks: tuple[str, ...]
    algos: tuple[str, ...]
    reward_scales: tuple[float, ...] = (1.0,)
    settings: dict = field(default_factory=dict)  # extra `dsact train` settings
    train_args: tuple[str, ...] = ()    # `dsact train` flags of every run
    iterations: int | None = None       # per run (default: the task's, else the paper's)
    eval_every: int | None = None       # default: default_eval_every(iterations)
    seeds: tuple[int, ...] = PAPER_SEEDS
    env_ids: dict = field(default_factory=dict)  # task -> the env id run instead of the table's


# The paper's tables: CarRacing (pixels, 500k iterations) runs when named with --tasks;
# MobileRobot is its application.
_ALL_TASKS = tuple(t for t in TASKS if t not in ("CarRacing", "MobileRobot", *DISCRETE_TASKS))
_BENCH_ALGOS = ("dsac-t", "dsacv1", "sac", "td3", "ddpg", "ppo", "trpo")
MUJOCO_100K = ("HalfCheetah", "Hopper", "Walker2d", "Ant", "Humanoid")

EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in [
    Experiment("benchmark", "Table 2 (average final return) and Fig. 2 (learning curves)",
               _ALL_TASKS, _BENCH_ALGOS),
    Experiment("bias", "Table 3 (value-estimation bias)", _ALL_TASKS,
               ("dsac-t", "dsacv1", "sac", "td3", "ddpg"), settings={"bias": True}),
    Experiment("ablation-stability", "Fig. 4 (without expected value substitution / with a"
               " single distribution)", ("Humanoid",), ("dsac-t", "dsac-t-no-evs", "dsac-t-no-twin")),
    Experiment("ablation-reward-scale", "Fig. 5 (variance-based adjustment vs fixed b = 20"
               " across reward scales)", ("HalfCheetah",), ("dsac-t", "dsac-t-no-va"),
               reward_scales=(0.01, 0.1, 1.0, 10.0),
               # the paper's setting: alpha starts where it would at scale 1, whatever the scale
               train_args=("--init-alpha-scaling", "fixed")),
    Experiment("cost", "seconds per 1000 iterations (Section: computational cost)", ("Humanoid",),
               ("dsac-t", "dsacv1", "sac", "td3", "ddpg"), settings={"cost": True}),
    # The field's sample-efficiency table: the published curves (CrossQ, SimbaV2, XQC, FlashSAC;
    # benchmarks/published.py) are Gymnasium v4 tasks at 100,000 env steps, Ant without its
    # contact forces (27 observations), evaluated every 5,000 env steps on 10 episodes.
    Experiment("mujoco-100k", "the MuJoCo 100k-env-step table of the sample-efficiency"
               " literature (fast preset)", MUJOCO_100K, ("dsac-t",), iterations=100_000,
               eval_every=5_000, seeds=(1, 2, 3, 4, 5), env_ids={"Ant": "Ant-v4"},
               train_args=("--protocol", "fast", "--eval-episodes", "10")),
    # Discrete actions: the categorical DSAC-T and discrete SAC at each task's budget (the
    # RL Zoo's QR-DQN's); benchmarks/peers.py runs SB3's DQN and QR-DQN beside them.
    Experiment("discrete", "DSAC-T and SAC on discrete actions (not in the paper)",
               DISCRETE_TASKS, ("dsac-t", "sac"), eval_every=2_500, seeds=(1, 2, 3),
               train_args=("--protocol", "fast", "--eval-episodes", "10")),
]}


@dataclass
class RunSpec:
    task: str
    env_id: str
    algo: str
    seed: int
    reward_scale: float
    iterations: int
    name: str
    extra: list[str]
    group: str = ""  # a subfolder of the sweep directory: its run in OUT/GROUP/runs/NAME

    def run_dir(self, sweep_dir: Path) -> Path:
        return Path(sweep_dir) / self.group / "runs" / self.name

    def log_path(self, sweep_dir: Path) -> Path:
        return Path(sweep_dir) / self.group / f"{self.name}.log"

    def command(self, out: Path) -> list[str]:
        return [sys.executable, "-m", "dsact", "train", "--env", self.env_id, "--algo", self.algo,
                "--seed", str(self.seed), "--iterations", str(self.iterations),
                "--reward-scale", repr(self.reward_scale), "--out", str(out),
                "--run-name", self.name, "--no-progress", *self.extra]


def default_eval_every(iterations: int) -> int:
    """About 50 points per curve, at most the authors' code's 2,500 iterations apart."""
    return max(1, min(2500, iterations // 50))


def checkpoint_every(iterations: int, eval_every: int) -> int:
    """A checkpoint about every 10% of the run, at an evaluation."""
    return max(eval_every, (iterations // 10) // eval_every * eval_every)


def plan(experiment: str, tasks=None, algos=None, seeds=None, iterations: int | None = None,
         eval_every: int | None = None, extra_args: list[str] | None = None) -> list[RunSpec]:
    """The runs of ``experiment`` (a name in EXPERIMENTS), with optional narrowing."""
    if experiment not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {experiment!r}; choose one of {', '.join(EXPERIMENTS)}")
    exp = EXPERIMENTS[experiment]
    tasks = [resolve_task(t).name for t in (tasks or exp.tasks)]
    algos = list(algos or exp.algos)
    for a in algos:
        registry.get(a)  # a clear error for an unknown name
    seeds = [int(s) for s in (seeds or exp.seeds)]
    if iterations is not None and int(iterations) < 1:
        raise ConfigError(f"--iterations must be positive; got {iterations}")
    given_iterations = iterations or exp.iterations
    given_eval_every = eval_every or exp.eval_every
    runs = []
    for task in tasks:
        t = TASKS[task]
        # the paper's budget, or the task's own (CarRacing: the official 500k)
        iterations = int(given_iterations
                         or task_overrides(t.env_id).get("iterations", PAPER_ITERATIONS))
        eval_every = given_eval_every
        if eval_every is None:
            eval_every = default_eval_every(iterations)
        for algo in algos:
            if exp.settings.get("bias") and registry.get(algo).on_policy:
                continue
            if len(t.obs_shape) == 3 and not registry.get(algo).images:
                continue  # PPO, TRPO, RAC-SAC take flat observations (as in the paper's table)
            for scale in exp.reward_scales:
                for seed in seeds:
                    name = f"{task}__{algo}__s{seed}" + (f"__rs{scale:g}" if len(exp.reward_scales) > 1 else "")
                    extra = ["--eval-every", str(eval_every),
                             "--checkpoint-every", str(checkpoint_every(iterations, eval_every))]
                    if exp.settings.get("bias"):  # the bias at every 5th evaluation
                        extra += ["--bias-every", str(5 * eval_every)]
                    runs.append(RunSpec(task, exp.env_ids.get(task, t.env_id), algo, seed,
                                        float(scale), iterations, name,
                                        extra + list(exp.train_args) + list(extra_args or [])))
    # seed-major: a sweep cut short has every task at its first seeds, not all seeds of a few
    return sorted(runs, key=lambda r: seeds.index(r.seed))


def _where(run_dir: Path, iterations: int) -> str:
    """Where a run under way stands: its newest evaluation, from progress.csv."""
    rec = load_run(run_dir)
    if rec is None:
        return f"no evaluation yet (of {iterations:,} iterations)"
    it = int(rec.progress["iteration"][-1])
    return (f"iteration {it:,} of {iterations:,}, eval return"
            f" {rec.progress['eval_return_mean'][-1]:.1f}")


def run_status(run_dir: Path, iterations: int) -> str:
    """``done``, ``resumable`` (has a checkpoint), ``partial`` (no checkpoint) or ``new``."""
    from ..runs.checkpoint import list_checkpoints
    if not run_dir.exists():
        return "new"
    rec = load_run(run_dir)
    if rec is not None and rec.done and rec.iterations == iterations \
            and (run_dir / "policy_final.msgpack").is_file():
        return "done"
    return "resumable" if list_checkpoints(run_dir) else "partial"


#: Seconds between the lines that say where each run under way stands.
HEARTBEAT_S = 300.0


#: XLA's flags for a run pinned to one core: one compute thread (an unpinned JAX process
#: starts one per core, and two of them oversubscribe a 2-core machine).
ONE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def core_slots(jobs: int) -> queue.Queue | None:
    """One core per job, when ``jobs`` > 1 and this process may use that many cores; else None
    (the runs are not pinned). Two pinned single-thread runs did 1.24x the updates per second
    of one two-thread run on a 2-core machine (docs/experiments.md)."""
    try:
        cores = sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return None
    if jobs < 2 or len(cores) < jobs:
        return None
    slots: queue.Queue = queue.Queue()
    for core in cores[:jobs]:
        slots.put(core)
    return slots


def _pinned(core: int | None) -> tuple[dict, object]:
    """The environment and pre-exec hook of a run on ``core`` (None: as this process)."""
    env = {**os.environ, "MPLBACKEND": "Agg"}
    if core is None:
        return env, None
    env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {ONE_THREAD_XLA}".strip()
    return env, lambda: os.sched_setaffinity(0, {core})


def recorded_machines(out: Path) -> list[str]:
    """The machines that have run the sweep in ``out`` so far (its sweep.json's list)."""
    try:
        return list(json.loads((Path(out) / "sweep.json").read_text()).get("machines", []))
    except (OSError, ValueError):
        return []


def _machines(out: Path) -> list[str]:
    """The machines that ran this sweep so far, with this one added."""
    from ..bench import machine

    seen = recorded_machines(out)
    return seen + [m for m in [machine()] if m not in seen]


def keeps(run_dir: Path) -> str | None:
    """What a run directory without a checkpoint holds that starting its run again would
    lose (None: nothing; a run stopped before its first checkpoint, which the same command
    rebuilds exactly): a user's files, or a finished run's results (its final policy, at
    another iteration target or with its checkpoints deleted)."""
    from ..runs.rundir import RUN_ENTRIES, run_files

    names = run_files(run_dir)
    foreign = [n for n in names if n not in RUN_ENTRIES]
    if foreign:
        return "files a run does not write: " + ", ".join(foreign[:3]) + (
            ", ..." if len(foreign) > 3 else "")
    if "policy_final.msgpack" in names:
        rec = load_run(run_dir)
        at = "" if rec is None else f" at iteration {int(rec.progress['iteration'][-1]):,}"
        return f"a run finished{at}, its checkpoints gone"
    return None


def check_partial_runs(runs: list[RunSpec], out: Path, overwrite: bool = False) -> None:
    """Refuse a sweep that would have to remove run directories it cannot continue (no
    checkpoint) and whose content it cannot rebuild (:func:`keeps`): a user's files always
    (``--overwrite`` removes only a run's own), a finished run's results unless
    ``overwrite``. Nothing is changed by a refusal."""
    kept = [(r, why) for r in runs if run_status(r.run_dir(out), r.iterations) == "partial"
            for why in [keeps(r.run_dir(out))] if why is not None]
    foreign = [(r, why) for r, why in kept if why.startswith("files")]
    if foreign or (kept and not overwrite):
        shown = "; ".join(f"{r.run_dir(out)} ({why})" for r, why in (foreign or kept)[:3])
        more = "; ..." if len(foreign or kept) > 3 else ""
        n = len(foreign or kept)
        what = ("move those files away (--overwrite removes only a run's own files)"
                if foreign else "move them away to keep them, or give --overwrite to"
                " remove them and start those runs again")
        raise ConfigError(
            f"{n} run director{'y' if n == 1 else 'ies'} of this sweep cannot be continued (no"
            f" checkpoint) and hold{'s' if n == 1 else ''} what starting again would lose:"
            f" {shown}{more}. Nothing was changed; {what}")


def run_sweep(runs: list[RunSpec], out: Path, jobs: int = 1, log=print, experiment: str = "",
              heartbeat_s: float = HEARTBEAT_S, overwrite: bool = False) -> dict:
    """Run what is not done yet, ``jobs`` processes at a time; returns counts per outcome.
    Each run's start is logged, and every ``heartbeat_s`` seconds where each run under way
    stands (its newest evaluation). With ``jobs`` > 1 each run is pinned to a core of its own
    with one XLA thread (:func:`core_slots`). A finished run directory without a checkpoint
    is started again only with ``overwrite`` (:func:`check_partial_runs`).
    SIGINT/SIGTERM stop the sweep: the runs under way get SIGTERM (each checkpoints and exits;
    they run in sessions of their own, so a terminal's Ctrl-C reaches them once, through the
    sweep), no further run starts, and ``stopped`` counts the runs left for a rerun."""
    if jobs < 1:
        raise ConfigError(f"--jobs must be positive; got {jobs}")
    out = Path(out)
    check_partial_runs(runs, out, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    for runs_dir in {r.run_dir(out).parent for r in runs}:
        runs_dir.mkdir(parents=True, exist_ok=True)
    serialization.atomic_write_bytes(out / "sweep.json", (json.dumps(
        {"experiment": experiment, "machines": _machines(out), "runs": [asdict(r) for r in runs]},
        indent=1) + "\n").encode())
    todo, counts = [], {"skipped": 0, "resumed": 0, "started": 0, "failed": 0, "stopped": 0}
    for r in runs:
        status = run_status(r.run_dir(out), r.iterations)
        if status == "done":
            counts["skipped"] += 1
            _complete_files(r.run_dir(out))
        else:
            todo.append((r, status))
    log(f"sweep {experiment}: {len(runs)} runs, {counts['skipped']} already done,"
        f" {len(todo)} to run, {jobs} at a time")
    sweep = _Sweep(out, log, heartbeat_s, core_slots(jobs))
    if sweep.slots:
        log(f"sweep {experiment}: each run pinned to a core of its own, one XLA thread each")
    with sweep.stopped_by_signals():
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            for outcome in pool.map(sweep.one, todo):
                counts[outcome] += 1
    log(f"sweep {experiment}: {counts}")
    if counts["stopped"]:
        log(f"sweep {experiment} stopped by a signal: the runs under way were told to checkpoint"
            " and stop; rerun the same command to continue")
    return counts


def _complete_files(run_dir: Path) -> None:
    """The learning curve of a finished run that lacks it (a run stopped while writing its
    last files): drawn again from its progress.csv."""
    if not (run_dir / "learning_curve.png").is_file():
        from ..runs.logger import plot_learning_curve

        rec = load_run(run_dir)
        plot_learning_curve(run_dir, f"{rec.algo} on {rec.env_id}" if rec else None)


class _Sweep:
    """The runs of one sweep under way: their processes, the cores they hold, the stop flag."""

    def __init__(self, out: Path, log, heartbeat_s: float, slots: queue.Queue | None):
        self.out, self.log, self.heartbeat_s, self.slots = out, log, heartbeat_s, slots
        self.procs: set[subprocess.Popen] = set()
        self.lock = threading.Lock()
        self.stopping = threading.Event()  # after SIGINT/SIGTERM no run starts

    def one(self, item) -> str:
        """One run to its end: resumed from its checkpoint, else started afresh."""
        r, status = item
        if self.stopping.is_set():
            return "stopped"
        run_dir = r.run_dir(self.out)
        if status == "resumable":
            cmd = [sys.executable, "-m", "dsact", "train", "--resume", str(run_dir),
                   "--iterations", str(r.iterations), "--no-progress"]
            outcome = "resumed"
        else:  # an unfinished run without a checkpoint (or one --overwrite gave up) starts over
            cmd, outcome = r.command(run_dir.parent), "started"
            if status == "partial":
                cmd.append("--overwrite")  # removes only a run's own files (runs.md)
        core = self.slots.get() if self.slots else None
        try:
            return self._run(r, cmd, outcome, core)
        finally:
            if self.slots:
                self.slots.put(core)

    def _run(self, r: RunSpec, cmd: list[str], outcome: str, core: int | None) -> str:
        run_dir, log_path, name = r.run_dir(self.out), r.log_path(self.out), Path(r.group) / r.name
        env, pin = _pinned(core)
        t0 = time.perf_counter()
        with open(log_path, "a") as logf:
            with self.lock:
                if self.stopping.is_set():
                    return "stopped"
                # A session of its own: a terminal's Ctrl-C goes to the sweep alone, which
                # passes one SIGTERM on (a run that got both would abort its checkpoint).
                p = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, env=env,
                                     preexec_fn=pin, start_new_session=True)
                self.procs.add(p)
            where = "" if core is None else f" on core {core}"
            self.log(f"  {'resuming' if outcome == 'resumed' else 'starting'} {name}{where}"
                     f" (log: {log_path})")
            while True:
                try:
                    code = p.wait(timeout=self.heartbeat_s)
                    break
                except subprocess.TimeoutExpired:
                    self.log(f"  running  {name}: {_where(run_dir, r.iterations)},"
                             f" {time.perf_counter() - t0:.0f} s")
            with self.lock:
                self.procs.discard(p)
        done = run_status(run_dir, r.iterations) == "done"
        if self.stopping.is_set() and (code != 0 or not done):
            self.log(f"  stopped  {name} (exit {code}); a rerun continues it")
            return "stopped"
        if code != 0 or not done:
            self.log(f"  FAILED {name} (exit {code}); see {log_path}")
            return "failed"
        self.log(f"  {outcome:8s} {name}: done in {time.perf_counter() - t0:.0f} s")
        return outcome

    def stop(self, signum, frame) -> None:
        """SIGINT/SIGTERM, passed on: each run under way checkpoints and stops."""
        with self.lock:
            self.stopping.set()
            for p in self.procs:
                p.send_signal(signal.SIGTERM)

    @contextlib.contextmanager
    def stopped_by_signals(self):
        """SIGINT/SIGTERM call :meth:`stop` inside the block (in the main thread only)."""
        old = None
        if threading.current_thread() is threading.main_thread():
            old = {s: signal.signal(s, self.stop) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, h in (old or {}).items():
                signal.signal(s, h)
