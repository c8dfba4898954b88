"""Checkpoint size, write time and resume time for a Humanoid-shaped run with a filled buffer.

    python benchmarks/checkpoint_size.py [--transitions N]

Fills the replay buffer with N synthetic Humanoid-v4-shaped transitions (obs 376, act 17),
writes one full-state checkpoint and resumes from it, printing one JSON line with the sizes,
the write and resume times and the process's peak resident memory after the write and overall
(the streamed format needs about one copy of the buffer, not several).
"""

import argparse
import gc
import json
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from dsact.config import build_config
from dsact.training.lifecycle import resume_run, start_run


def _peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # KiB on Linux


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--transitions", type=int, default=1_000_000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        run = Path(d) / "run"
        cfg = build_config(env_id="Humanoid-v4", iterations=1, progress=False, tensorboard=False,
                           eval_episodes=1)
        t = start_run(cfg, run)
        rng = np.random.default_rng(0)
        chunk = 100_000
        for start in range(0, args.transitions, chunk):
            n = min(chunk, args.transitions - start)
            t.buffer.add({"obs": rng.standard_normal((n, 376), np.float32),
                          "action": rng.uniform(-0.4, 0.4, (n, 17)).astype(np.float32),
                          "reward": rng.standard_normal(n, np.float32),
                          "next_obs": rng.standard_normal((n, 376), np.float32),
                          "terminated": np.zeros(n, np.float32)})
        path, size, write_s = t.checkpoint()
        buffer_bytes = t.buffer.nbytes
        rss_after_fill = _peak_rss_gb()
        t.close()
        del t  # free the filled buffer before resuming, as a fresh process would be
        gc.collect()
        t0 = time.perf_counter()
        r = resume_run(run)
        resume_s = time.perf_counter() - t0
        assert len(r.buffer) == args.transitions
        r.close()
        print(json.dumps({"transitions": args.transitions, "buffer_bytes": buffer_bytes,
                          "checkpoint_bytes": size, "write_s": round(write_s, 2),
                          "resume_s": round(resume_s, 2),
                          "peak_rss_gb_after_write": round(rss_after_fill, 2),
                          "peak_rss_gb_total": round(_peak_rss_gb(), 2)}))


if __name__ == "__main__":
    main()
