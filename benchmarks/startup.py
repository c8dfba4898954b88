"""How long a run takes to start learning: the seconds before its first update is done.

    python benchmarks/startup.py --env Pendulum-v1 [--protocol sample-efficient] [--rounds 5] \
        [--against OTHER_SRC] [--json]

Each measurement is a fresh process (as a user's run is), with the compilation cache warm (one
uncounted process per source fills it first). The child times, with ``time.perf_counter``:

* ``import_s``: importing dsact's trainer (JAX, gymnasium, ...);
* ``construct_s``: ``Trainer(...)``: envs, networks, optimiser state, buffer;
* ``warmup_s``: the uniform-random warm-up (``warmup`` env steps);
* ``first_update_s``: from ``run()`` to the end of its first iteration: opening the log (which
  learns the metric names by tracing the update), tracing and compiling (or loading from the
  cache) each update program, the first update, its env steps;
* ``to_first_update_s`` = warmup + first update: the part of the run's wall clock that
  ``benchmarks/peers.py`` counts before the first update is in (its clock starts after
  construction);
* ``policy_load_s``: in another fresh process, ``dsact.Policy.load`` of the policy file the
  run saved after its first update (what ``dsact eval``, export and a deployed policy start
  with), and ``first_action_s``: its first action after that.

``--against SRC`` (another checkout's ``src`` folder, e.g. a ``git worktree`` of an earlier
commit) runs the same measurement with that code, alternating with this checkout's in every
round, and prints the median per round of this / that for each part: a ratio measured in one
run, so the machine's load affects both alike.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PARTS = ("import_s", "construct_s", "warmup_s", "first_update_s", "to_first_update_s",
         "policy_load_s", "first_action_s")
HERE_SRC = Path(__file__).resolve().parents[1] / "src"


def _child(args) -> None:
    t0 = time.perf_counter()
    from dsact.config import build_config
    try:
        from dsact.training import Trainer
    except ImportError:  # a checkout from before the training package
        from dsact.train import Trainer
    t1 = time.perf_counter()
    cfg = build_config(env_id=args.env, protocol=args.protocol, seed=1, iterations=10**9,
                       eval_every=10**9, progress=False, tensorboard=False, checkpoint_every=0)
    trainer = Trainer(cfg, Path(args.child) / "run", mode="overwrite")
    t2 = time.perf_counter()
    trainer.warmup()
    t3 = time.perf_counter()
    done = []
    trainer.run(10**9, lambda info: (done.append(time.perf_counter()), False)[1])
    trainer.save_policy(Path(args.child) / "policy.msgpack")
    trainer.close()
    out = {"import_s": t1 - t0, "construct_s": t2 - t1, "warmup_s": t3 - t2,
           "first_update_s": done[0] - t3, "to_first_update_s": done[0] - t2}
    print("RESULT " + json.dumps(out), flush=True)


def _child_load(args) -> None:
    import numpy as np
    from dsact.policy.jax_policy import Policy
    t0 = time.perf_counter()
    policy = Policy.load(Path(args.child_load) / "policy.msgpack")
    t1 = time.perf_counter()
    policy(np.zeros(policy.spec.obs_shape, np.float32))
    t2 = time.perf_counter()
    print("RESULT " + json.dumps({"policy_load_s": t1 - t0, "first_action_s": t2 - t1}),
          flush=True)


def _measure(args, src: Path, tmp: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(src), "MPLBACKEND": "Agg"}
    env.setdefault("JAX_PLATFORMS", "cpu")
    out = {}
    for child in (["--child", str(tmp)], ["--child-load", str(tmp)]):
        res = subprocess.run([sys.executable, __file__, "--env", args.env, "--protocol",
                              args.protocol, *child], env=env, capture_output=True, text=True)
        lines = [x for x in res.stdout.splitlines() if x.startswith("RESULT ")]
        if res.returncode or not lines:
            sys.exit(f"startup.py: the measurement with {src} failed:\n{res.stderr[-3000:]}")
        out.update(json.loads(lines[-1].removeprefix("RESULT ")))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Pendulum-v1")
    p.add_argument("--protocol", default="sample-efficient")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--against", type=Path, default=None,
                   help="another checkout's src folder, measured alternately with this one")
    p.add_argument("--json", action="store_true", help="one JSON line instead of the table")
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--child-load", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        return _child(args)
    if args.child_load:
        return _child_load(args)
    if args.rounds < 1:
        p.error("--rounds must be at least 1")
    sources = {"this": HERE_SRC}
    if args.against is not None:
        if not any((args.against / "dsact" / t).exists() for t in ("training", "train.py")):
            p.error(f"--against {args.against}: no dsact trainer there; give a checkout's"
                    " src folder (e.g. git worktree add /tmp/old <commit>; --against /tmp/old/src)")
        sources["against"] = args.against.resolve()
    rows: dict[str, list[dict]] = {name: [] for name in sources}
    with tempfile.TemporaryDirectory(prefix="dsact-startup-") as tmp:
        for src in sources.values():  # fills the compilation cache; not counted
            _measure(args, src, Path(tmp))
        for r in range(args.rounds):
            for name, src in sources.items():
                rows[name].append(_measure(args, src, Path(tmp)))
            if not args.json:
                print(f"round {r + 1}: " + "; ".join(
                    f"{name} {rows[name][-1]['to_first_update_s']:.2f} s to the first update"
                    for name in sources), flush=True)
    res = {"env": args.env, "protocol": args.protocol, "rounds": args.rounds,
           **{name: {k: round(statistics.median(x[k] for x in rows[name]), 3) for k in PARTS}
              for name in sources}}
    if "against" in sources:
        res["ratio"] = {k: round(statistics.median(a[k] / b[k] for a, b in
                                                   zip(rows["this"], rows["against"])), 3)
                        for k in PARTS}
    if args.json:
        print(json.dumps(res))
        return
    print(f"{args.env}, {args.protocol}: median seconds over {args.rounds} rounds")
    print(f"{'source':12}" + "".join(f"{k:>19}" for k in PARTS))
    for name in sources:
        print(f"{name:12}" + "".join(f"{res[name][k]:19.3f}" for k in PARTS))
    if "ratio" in res:
        print(f"{'this/against':12}" + "".join(f"{res['ratio'][k]:19.3f}" for k in PARTS))


if __name__ == "__main__":
    main()
