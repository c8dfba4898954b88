"""How much the choice of evaluation start states moves a measured return.

    python benchmarks/eval_start_states.py RUN_DIR [--random 100]

Plays the run's final deterministic policy from (a) the one fixed set of start states that
earlier versions reused at every evaluation (episode k reset with seed
run_seed + 1_000_003 + k), (b) the states of the run's last evaluation (fresh per evaluation) and (c) N random start states, and prints one JSON line with the three means
(and the standard error of (c)). A fixed set far from (c) biases every point of a curve.
"""

import argparse
import json
from pathlib import Path

import numpy as np

from dsact.api import load_policy
from dsact.config import config_from_dict
from dsact.envs import make_env
from dsact.evaluate import Evaluator


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--random", type=int, default=100)
    args = ap.parse_args()
    cfg = config_from_dict(json.loads((args.run_dir / "config.json").read_text()))
    rc = cfg.run
    act, _ = load_policy(args.run_dir / "policy_final.msgpack")
    env = make_env(rc.env_id)

    def returns(seeds):
        out = []
        for s in seeds:
            obs, _ = env.reset(seed=int(s))
            total, done = 0.0, False
            while not done:
                obs, r, term, trunc, _ = env.step(np.asarray(act(obs[None].astype(np.float32)))[0])
                total, done = total + float(r), term or trunc
            out.append(total)
        return np.array(out)

    k = rc.eval_episodes
    old = returns([rc.seed + 1_000_003 + i for i in range(k)])
    last = Evaluator([], k, rc.seed + 1_000_003, rc.env_id).start_seeds(rc.iterations)
    rand = returns(np.random.SeedSequence(12345).generate_state(args.random))
    print(json.dumps({
        "run_dir": str(args.run_dir), "env_id": rc.env_id, "seed": rc.seed, "episodes": k,
        "old_fixed_states_mean": round(float(old.mean()), 2),
        "last_evaluation_states_mean": round(float(returns(last).mean()), 2),
        "random_states": args.random, "random_states_mean": round(float(rand.mean()), 2),
        "random_states_sem": round(float(rand.std(ddof=1) / np.sqrt(len(rand))), 2)}))


if __name__ == "__main__":
    main()
