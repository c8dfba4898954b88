"""Reliability figures: what happens to a run directory when things go wrong.

    python benchmarks/reliability.py [--trials N] [--seed S] [--json]

Runs small `dsact train` processes (Pendulum-v1, 32x32 networks, 100 iterations, a
checkpoint every 10) and, for each case, checks the run directory against a reference run that went
straight through. "rows lost" counts the reference's progress.csv rows (without the timing
columns wall_s and eval_s) that are missing or different at the end; "intact" means a run
that must be left alone has exactly its old files.

Cases:
  kill -9 during training        SIGKILL at a random moment of the training (uniform between
                                 the first checkpoint and the reference run's end), then
                                 `--resume` to the end
  kill -9 at start-up            SIGKILL before the first checkpoint, then `--overwrite`
  kill -9 inside a checkpoint    the process dies half-way through writing a checkpoint, then
                                 `--resume`
  SIGINT, then resume            SIGINT after a random row of 1-8 (of 10): checkpoint and
                                 exit 130, then `--resume`; every row, those
                                 after the stop included, must equal the reference's (the
                                 stop's checkpoint keeps the episodes under way)
  second run, same directory     started while the first runs: must exit 2; the first's rows
  train into a finished run      must exit 2; the old run stays intact
  resume to a smaller total      must exit 2; the run stays intact
  export onto its own input      `dsact export P --out P`: must exit 2; the policy stays intact
  --overwrite on user files      a folder of a user's files (no run), and a run that also holds
                                 a user's file: both must exit 2 and stay intact
  fork onto its own source       `train --init-from RUN/checkpoints/ckpt_N --run-name RUN
                                 --overwrite`: must exit 2; the source run stays intact
  export onto another export     `dsact export P` when P's default .npz already holds another
                                 policy's export: must exit 2; the file stays intact
  sweep over a checkpointless    `suite run` with another --iterations over a finished run
  finished run                   whose checkpoints were deleted and which holds a user's notes:
                                 must exit 2 and leave it intact (with and without --overwrite)
  full disk, every writer        `export` (npz, ONNX), `robot figures`, `robot eval --out`,
                                 `eval --render-video`, `suite report` where no file may grow
                                 past 200 bytes (RLIMIT_FSIZE: writes fail as on a full disk):
                                 each must exit 2 with one line and leave no file behind
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ITER, CKPT = 100, 10
BASE = ["--env", "Pendulum-v1", "--iterations", str(ITER), "--checkpoint-every", str(CKPT),
        "--hidden-sizes", "32", "32", "--batch-size", "32", "--warmup", "200",
        "--eval-every", "10", "--eval-episodes", "2", "--no-tensorboard", "--no-progress",
        "--seed", "7"]


def dsact(*args, env=None, wait=True):
    cmd = [sys.executable, "-m", "dsact", *args]
    if not wait:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env)
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)


def rows(run: Path) -> list[dict]:
    path = run / "progress.csv"
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in ("wall_s", "eval_s")}
                for r in csv.DictReader(f)]


def lost(reference: list[dict], got: list[dict]) -> int:
    return sum(1 for i, r in enumerate(reference) if i >= len(got) or got[i] != r)


def snapshot(run: Path) -> dict[str, bytes]:
    return {p.relative_to(run).as_posix(): p.read_bytes() for p in sorted(run.rglob("*"))
            if p.is_file() and p.name != ".lock"}


def train(out: Path, name: str, *extra, env=None, wait=True):
    return dsact("train", *BASE, "--out", str(out), "--run-name", name, *extra, env=env, wait=wait)


def finish(run: Path) -> str:
    """Bring a broken run to its end: resume from a checkpoint, or start over without one."""
    if (run / "checkpoints").is_dir() and any((run / "checkpoints").glob("ckpt_*.msgpack")):
        p = dsact("train", "--resume", str(run))
        how = "resume"
    else:
        p = train(run.parent, run.name, "--overwrite")
        how = "overwrite (no checkpoint yet)"
    if p.returncode != 0:
        raise RuntimeError(f"{how} failed: {p.stderr[-500:]}")
    return how


def _small_files() -> None:
    """In the child: no file may grow past 200 bytes, smaller than any output, so every write
    of one fails (EFBIG) as it would on a full disk."""
    import resource

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (200, 200))


def full_disk_cases(work: Path, run: Path) -> list[tuple[str, list[str], Path | None]]:
    """Every command that writes an output: (name, argv, the folder it writes; None: the
    current directory)."""
    policy = str(run / "policy_final.msgpack")
    sweep = work / "sweep"
    return [("export npz", ["export", policy, "--out", "p.npz"], None),
            ("export onnx", ["export", policy, "--format", "onnx", "--out", "p.onnx"], None),
            ("robot figures", ["robot", "figures", "--controller", "classical", "--out", "."],
             None),
            ("robot eval --out", ["robot", "eval", "--controller", "classical", "--scenarios",
                                  "1", "--no-progress", "--out", "r.json"], None),
            ("eval --render-video", ["eval", policy, "--episodes", "1", "--render-video",
                                     "v.gif"], None),
            ("suite report", ["suite", "report", str(sweep)], sweep / "report")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=5, help="trials of each kill case")
    ap.add_argument("--seed", type=int, default=0, help="seeds the kill times")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rnd = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="dsact-reliability-"))
    results = []

    def record(case, trials, failures, rows_lost, note):
        results.append({"case": case, "trials": trials, "failures": failures,
                        "rows_lost": rows_lost, "note": note})
        if not args.json:
            print(f"{case:34s} trials {trials:2d}  failures {failures}  rows lost {rows_lost}"
                  f"  {note}", flush=True)

    def first_checkpoint(proc, run: Path) -> float | None:
        """Wait for the run's first checkpoint; the time it appeared, or None if it ended."""
        while proc.poll() is None:
            if (run / "checkpoints").is_dir() and any((run / "checkpoints").glob("ckpt_*.msgpack")):
                return time.perf_counter()
            time.sleep(0.02)
        return None

    try:
        ref = train(work, "reference", wait=False)
        t_first = first_checkpoint(ref, work / "reference")
        ref.communicate()
        training = time.perf_counter() - t_first  # from the first checkpoint to the end
        assert ref.returncode == 0
        reference = rows(work / "reference")
        assert len(reference) == ITER // 10

        def kill_case(case, start_after_checkpoint: bool):
            fails, total_lost, hows = 0, 0, {}
            for k in range(args.trials):
                name = f"{case.split()[-1]}{k}"
                p = train(work, name, wait=False)
                if start_after_checkpoint:
                    first_checkpoint(p, work / name)
                    time.sleep(rnd.uniform(0.0, training))
                else:
                    while not (work / name / "config.json").exists() and p.poll() is None:
                        time.sleep(0.02)
                    time.sleep(rnd.uniform(0.0, 1.0))
                p.send_signal(signal.SIGKILL)
                p.communicate()
                how = finish(work / name) if p.returncode != 0 else "finished before the kill"
                hows[how] = hows.get(how, 0) + 1
                n = lost(reference, rows(work / name))
                total_lost += n
                fails += n > 0
            record(case, args.trials, fails, total_lost,
                   "; ".join(f"{v}x {k}" for k, v in sorted(hows.items())))

        kill_case("kill -9 during training", True)
        kill_case("kill -9 at start-up", False)

        # kill -9 half-way through a checkpoint write
        fails, total_lost = 0, 0
        for k in range(args.trials):
            name = f"ckptkill{k}"
            at = CKPT * rnd.randint(1, ITER // CKPT)
            env = {**os.environ, "DSACT_TEST_KILL_IN_CHECKPOINT": str(at)}
            p = train(work, name, env=env)
            ok = p.returncode == 137
            finish(work / name)
            n = lost(reference, rows(work / name))
            total_lost += n
            fails += (n > 0) or not ok
        record("kill -9 inside a checkpoint write", args.trials, fails, total_lost,
               "torn temp file ignored, previous checkpoint resumed")

        # SIGINT then resume
        fails, total_lost, codes = 0, 0, []
        for k in range(args.trials):
            name = f"sigint{k}"
            p = train(work, name, wait=False)
            # mid-run, between scheduled checkpoints: after a random row of 1-8 (of 10)
            # and a random part of the next 10 iterations
            after_row = rnd.randint(1, 8)
            while p.poll() is None and len(rows(work / name)) < after_row:
                time.sleep(0.01)
            time.sleep(rnd.uniform(0.0, 0.1))
            p.send_signal(signal.SIGINT)
            _, err = p.communicate()
            codes.append(p.returncode)
            if p.returncode not in (0, 130):
                print(f"  {name}: exit {p.returncode}: {err.strip()[-300:]}", file=sys.stderr)
            before = rows(work / name)
            if p.returncode not in (0, 130):
                fails += 1
            if p.returncode == 130:
                finish(work / name)
            after = rows(work / name)
            # The stop's checkpoint keeps the episodes under way and the resume replays them:
            # every row, those after the stop too, is the straight run's.
            n = lost(reference, after)
            total_lost += n
            fails += n > 0 or len(after) != ITER // 10 or lost(before, after) > 0
        record("SIGINT, then resume", args.trials, fails, total_lost,
               f"exits {codes} (0: it had finished), then resumed; every row, after the stop"
               " too, the straight run's")

        # a second run into the same directory while the first runs
        first = train(work, "dup", wait=False)
        while not (work / "dup" / "config.json").exists() and first.poll() is None:
            time.sleep(0.05)
        second = train(work, "dup", "--seed", "8")
        first.communicate()
        n = lost(reference, rows(work / "dup"))
        record("second run, same directory", 1, int(second.returncode != 2 or n > 0), n,
               f"second exits {second.returncode}: {second.stderr.strip()[:60]}...")

        # train into a finished run; resume to a smaller total
        before = snapshot(work / "reference")
        again = train(work, "reference", "--seed", "8")
        intact = snapshot(work / "reference") == before
        record("train into a finished run", 1, int(again.returncode != 2 or not intact),
               lost(reference, rows(work / "reference")),
               f"exit {again.returncode}, old run {'intact' if intact else 'CHANGED'}")
        smaller = dsact("train", "--resume", str(work / "reference"), "--iterations", "20")
        intact = snapshot(work / "reference") == before
        record("resume to a smaller total", 1, int(smaller.returncode != 2 or not intact),
               lost(reference, rows(work / "reference")),
               f"exit {smaller.returncode}, run {'intact' if intact else 'CHANGED'}")

        # the user's own files: an export onto its input, --overwrite on folders holding them
        policy = work / "reference" / "policy_final.msgpack"
        before_policy = policy.read_bytes()
        p = dsact("export", str(policy), "--out", str(policy))
        intact = policy.read_bytes() == before_policy
        record("export onto its own input", 1, int(p.returncode != 2 or not intact), 0,
               f"exit {p.returncode}, policy {'intact' if intact else 'CHANGED'}")
        mine = work / "mine"
        (mine / "sub").mkdir(parents=True)
        (mine / "notes.txt").write_text("my notes")
        (mine / "sub" / "data.csv").write_text("1,2\n")
        (work / "reference" / "notes.txt").write_text("my notes")
        before_mine, before_ref = snapshot(mine), snapshot(work / "reference")
        codes = [train(work, name, "--overwrite").returncode for name in ("mine", "reference")]
        intact = snapshot(mine) == before_mine and snapshot(work / "reference") == before_ref
        record("--overwrite on user files", 2, sum(c != 2 for c in codes) + int(not intact), 0,
               f"exits {codes}, files {'intact' if intact else 'CHANGED'}")

        # a fork whose output is the run it reads from; an export onto a file it did not name
        source = work / "source"
        shutil.copytree(work / "reference", source)
        (source / "notes.txt").unlink()
        ckpt = sorted((source / "checkpoints").glob("ckpt_*.msgpack"))[0]
        before = snapshot(source)
        p = train(work, "source", "--init-from", str(ckpt), "--overwrite")
        intact = snapshot(source) == before
        record("fork onto its own source", 1, int(p.returncode != 2 or not intact),
               lost(reference, rows(source)),
               f"exit {p.returncode}, source {'intact' if intact else 'CHANGED'}")
        other = source / "policy_final.npz"
        made = dsact("export", str(source / "policy_best.msgpack"), "--out", str(other))
        before_other = other.read_bytes() if made.returncode == 0 else b""
        p = dsact("export", str(source / "policy_final.msgpack"))
        intact = made.returncode == 0 and other.read_bytes() == before_other
        record("export onto another export", 1, int(p.returncode != 2 or not intact), 0,
               f"exit {p.returncode}, {other.name} {'intact' if intact else 'CHANGED'}")

        # a sweep rerun over a finished run without checkpoints that holds a user's notes
        sweep = work / "sweep"
        one = ["suite", "run", "benchmark", "--tasks", "Reacher", "--algos", "dsac-t",
               "--seeds", "7", "--eval-every", "10", "--out", str(sweep),
               "--train-args", "--hidden-sizes 32 32 --batch-size 32 --warmup 200"
               " --eval-episodes 2 --no-tensorboard"]
        made = dsact(*one, "--iterations", "20")
        run = next((sweep / "runs").iterdir())
        shutil.rmtree(run / "checkpoints")
        (run / "NOTES.txt").write_text("my notes")
        before = snapshot(run)
        codes = [dsact(*one, "--iterations", "30", *flag).returncode for flag in ([], ["--overwrite"])]
        intact = snapshot(run) == before
        record("sweep rerun over a checkpointless finished run", 2,
               int(made.returncode != 0) + sum(c != 2 for c in codes) + int(not intact), 0,
               f"exits {codes}, run {'intact' if intact else 'CHANGED'}")

        # a full disk under every writer
        fails, notes = 0, []
        for what, argv, written in full_disk_cases(work, source):
            out = work / "disk"
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir()
            written = written or out
            before = snapshot(written) if written.is_dir() else {}
            p = subprocess.run([sys.executable, "-m", "dsact", *argv], capture_output=True,
                               text=True, cwd=out, preexec_fn=_small_files, timeout=600)
            lines = [line for line in p.stderr.splitlines() if line.strip()]
            left = sorted(set(snapshot(written)) - set(before)) if written.is_dir() else []
            # dsact's own output: one error line, last (SDL may say something of its own first)
            ok = (p.returncode == 2 and "Traceback" not in p.stderr and lines
                  and lines[-1].startswith("dsact: error: could not write")
                  and sum(line.startswith("dsact:") for line in lines) == 1 and not left)
            fails += not ok
            notes.append(f"{what} {'ok' if ok else f'exit {p.returncode}, left {left}'}")
        record("full disk, every writer", len(notes), fails, 0, "; ".join(notes))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if args.json:
        print(json.dumps(results))
    else:
        total = sum(r["rows_lost"] for r in results)
        print(f"rows lost in all: {total}; failures in all: {sum(r['failures'] for r in results)}")


if __name__ == "__main__":
    main()
