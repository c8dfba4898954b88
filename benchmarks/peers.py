"""dsact DSAC-T (each protocol preset) against the libraries users pick today, over seeds:
Stable-Baselines3's SAC (PyTorch) and SBX's SAC, TQC and CrossQ (JAX), each with its library's
defaults exactly as a user gets them, and CrossQ with a [256, 256] critic (``sbx-crossq-256``,
which CrossQ's authors say already works; SBX's default critic is [1024, 1024]). On discrete
actions: SB3's DQN and sb3-contrib's QR-DQN with the RL Zoo's tuned settings for the task
(:data:`ZOO`), against dsact's categorical DSAC-T.

    pip install -e '.[bench]'   # stable-baselines3, sbx-rl, sb3-contrib (torch, flax)
    python benchmarks/peers.py --env Pendulum-v1 --minutes 3 --eval-every-steps 1000 \
        --seeds 1 2 3 --target -200 --runs dsact-sample-efficient sbx-sac sb3-sac
    python benchmarks/peers.py --env CartPole-v1 --minutes 10 --env-steps 50000 \
        --eval-every-steps 2500 --seeds 1 2 3 --target 475 --reference sb3-qrdqn \
        --runs dsact-fast sb3-qrdqn sb3-dqn

Runs one process at a time (never side by side, so each has the whole machine), seed by seed,
and records the share of the machine's CPU time its hypervisor took during each run
(``steal_fraction``; the table flags a run above 5%, to be rerun).
dsact's runs use its compilation cache (dsact.compile_cache), so from the second dsact run of
the same shapes on a machine the seconds exclude compiling, as for a user's later runs;
``--cold-compile`` makes every dsact run compile as a first run does.
Each run trains until its *training* wall clock (evaluation time excluded, for all alike)
exceeds the budget, or (``--env-steps N``) until it has done N env steps, whichever comes
first: the literature's tables compare at fixed env steps (100,000 for MuJoCo). Every ``--eval-every-steps`` environment steps, from the first, each run is
evaluated the same way: 10 deterministic episodes from the start states of evaluation index
``env_steps`` (dsact's Evaluator, seed + 1000003). A dsact run collects its uniform-random
warm-up first; the evaluation points inside the warm-up are played by the initial policy
(which is the policy at those env steps: nothing is learned before the warm-up ends) and are
given the warm-up's wall time pro rata. The random policy's return on the same start states
(the first five evaluations) is stored too, as the baseline of the area under the curve.

Writes ``OUT/peers_<env>.csv`` (one row per evaluation: run, seed, env_steps,
train_wall_s, eval_return_mean, eval_return_std, the run's steal_fraction and package version;
after every run, so an interrupted benchmark keeps what it measured), ``.png`` (mean over seeds
with the min-max band, against env steps and against training seconds) and ``.md`` (the tables
of :func:`summarise` and :func:`versus`). ``--merge`` joins CSVs written elsewhere (another
machine, another budget of the same protocol); a run and seed measured here replace theirs.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from dsact.bench import cpu_ticks, steal_fraction
from dsact.config import PROTOCOL_PRESETS
from dsact.experiments.metrics import mean_range

SB3 = "sb3-sac"
RANDOM = "random-policy"
#: The peers: run name -> (package, algorithm class, keyword arguments beyond the defaults).
PEERS = {
    SB3: ("stable-baselines3", "SAC", {}),
    "sbx-sac": ("sbx-rl", "SAC", {}),
    "sbx-tqc": ("sbx-rl", "TQC", {}),
    "sbx-crossq": ("sbx-rl", "CrossQ", {}),
    "sbx-crossq-256": ("sbx-rl", "CrossQ",
                       {"policy_kwargs": {"net_arch": {"pi": [256, 256], "qf": [256, 256]}}}),
}
#: The discrete-action peers, with the RL Zoo's tuned settings for the task (rl-baselines3-zoo,
#: hyperparams/dqn.yml and qrdqn.yml; LunarLander-v3 takes the zoo's v2 entry): the settings a
#: user of SB3 starts from. ``n_timesteps`` is the zoo's budget, which its schedules
#: (exploration_fraction, a linear learning rate) are fractions of.
ZOO = {
    "sb3-dqn": {
        "CartPole-v1": dict(n_timesteps=200_000, learning_rate=2.5e-4, batch_size=512,
                            buffer_size=100_000, learning_starts=0, gamma=0.99,
                            target_update_interval=5000, train_freq=16, gradient_steps=4,
                            exploration_fraction=0.06, exploration_final_eps=0.11),
        "Acrobot-v1": dict(n_timesteps=150_000, learning_rate=2.5e-4, batch_size=512,
                           buffer_size=100_000, learning_starts=0, gamma=0.99,
                           target_update_interval=5000, train_freq=16, gradient_steps=4,
                           exploration_fraction=0.06, exploration_final_eps=0.11),
        "LunarLander-v3": dict(n_timesteps=150_000, learning_rate=8.8e-4, batch_size=32,
                               buffer_size=1_000_000, learning_starts=0, gamma=0.99,
                               target_update_interval=10_000, train_freq=16, gradient_steps=-1,
                               exploration_fraction=0.2, exploration_final_eps=0.1,
                               policy_kwargs=dict(net_arch=[256, 256])),
    },
    "sb3-qrdqn": {
        "CartPole-v1": dict(n_timesteps=50_000, learning_rate=2.3e-3, batch_size=64,
                            buffer_size=100_000, learning_starts=1000, gamma=0.99,
                            target_update_interval=10, train_freq=256, gradient_steps=128,
                            exploration_fraction=0.16, exploration_final_eps=0.04,
                            policy_kwargs=dict(net_arch=[256, 256], n_quantiles=10)),
        "Acrobot-v1": dict(n_timesteps=100_000, learning_rate=6.3e-4, batch_size=128,
                           buffer_size=50_000, learning_starts=0, gamma=0.99,
                           target_update_interval=250, train_freq=4, gradient_steps=-1,
                           exploration_fraction=0.12, exploration_final_eps=0.1,
                           policy_kwargs=dict(net_arch=[256, 256], n_quantiles=25)),
        "LunarLander-v3": dict(n_timesteps=100_000, learning_rate=("linear", 1.5e-3),
                               batch_size=128, buffer_size=100_000, learning_starts=10_000,
                               gamma=0.995, target_update_interval=1, train_freq=256,
                               gradient_steps=-1, exploration_fraction=0.24,
                               exploration_final_eps=0.18,
                               policy_kwargs=dict(net_arch=[256, 256], n_quantiles=170)),
    },
}
#: MinAtar has no RL Zoo entry: DQN as the MinAtar paper trains it (Young and Tian 2019: a
#: replay of 100,000, batch 32, one update per env step after 5,000, the target network every
#: 1,000, RMSprop lr 2.5e-4 alpha 0.95 eps 0.01 centred, one 3 x 3 conv of 16 channels and a
#: layer of 128), except the exploration: the paper anneals epsilon 1 -> 0.1 over its first
#: 100,000 frames of 5 million; here over the first 10% of MINATAR_STEPS (SB3's default
#: fraction: 10,000 env steps, whatever --env-steps is), so that a 100k-step run exploits for
#: most of it. QR-DQN the same, with
#: sb3-contrib's 200 quantiles.
MINATAR_STEPS = 100_000


def _minatar_settings(quantiles: int = 0) -> dict:
    kwargs = dict(features_extractor_class="minatar-conv", net_arch=[128],
                  optimizer_class="rmsprop",
                  optimizer_kwargs=dict(alpha=0.95, eps=0.01, centered=True))
    if quantiles:
        kwargs["n_quantiles"] = quantiles
    return dict(n_timesteps=MINATAR_STEPS, policy="CnnPolicy", learning_rate=2.5e-4,
                batch_size=32, buffer_size=100_000, learning_starts=5000, gamma=0.99,
                target_update_interval=1000, train_freq=1, gradient_steps=1,
                exploration_fraction=0.1, exploration_initial_eps=1.0,
                exploration_final_eps=0.1, policy_kwargs=kwargs)


for _game in ("Asterix", "Breakout", "Freeway", "Seaquest", "SpaceInvaders"):
    ZOO["sb3-dqn"][f"dsact/MinAtar-{_game}-v1"] = _minatar_settings()
    ZOO["sb3-qrdqn"][f"dsact/MinAtar-{_game}-v1"] = _minatar_settings(quantiles=200)


def _minatar_conv():
    """SB3's features extractor for MinAtar's 10 x 10 grids (SB3 gives the image channels
    first, scaled to [0, 1]): the MinAtar paper's conv, 16 channels 3 x 3 stride 1, ReLU,
    flattened; dsact's ``MinAtar-*`` tasks use the same encoder (their presets)."""
    import torch
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class MinAtarConv(BaseFeaturesExtractor):
        def __init__(self, observation_space):
            c, h, w = observation_space.shape
            super().__init__(observation_space, 16 * (h - 2) * (w - 2))
            self.net = torch.nn.Sequential(torch.nn.Conv2d(c, 16, 3, 1), torch.nn.ReLU(),
                                           torch.nn.Flatten())

        def forward(self, obs):
            return self.net(obs)

    return MinAtarConv


PEERS.update({"sb3-dqn": ("stable-baselines3", "DQN", {}),
              "sb3-qrdqn": ("sb3-contrib", "QRDQN", {})})
DSACT_RUNS = tuple(f"dsact-{p}" for p in PROTOCOL_PRESETS)
RUNS = DSACT_RUNS + tuple(PEERS)
EVAL_EPISODES = 10
STEAL_LIMIT = 0.05  # a run whose machine lost more of its CPU time than this is flagged
FIELDS = ("run", "seed", "env_steps", "train_wall_s", "eval_return_mean", "eval_return_std",
          "steal_fraction", "package")


def is_dsact(run: str) -> bool:
    """Whether ``run`` names a dsact run: a preset (``dsact-paper``) or a ``--label``'s
    variant of one (``dsact-sample-efficient+layernorm``)."""
    return run.startswith("dsact-")


def env_id_of(name: str) -> str:
    """The env id of a task of the suite (``Ant`` -> its registered id); an env id as given."""
    from dsact.envs.tasks import TASKS
    return TASKS[name].env_id if name in TASKS else name


def file_name(env_id: str) -> str:
    """``env_id`` as a file name: a namespaced id (``dsact/Ant-v4-contact``) without its
    namespace."""
    return env_id.split("/")[-1]


def _evaluator(env_id: str, seed: int):
    from dsact.envs import make_env
    from dsact.evaluate import Evaluator
    return Evaluator([lambda: make_env(env_id) for _ in range(EVAL_EPISODES)], EVAL_EPISODES,
                     seed + 1_000_003, env_id)


def _row(env_steps: int, wall: float, returns) -> dict:
    return {"env_steps": int(env_steps), "train_wall_s": round(wall, 2),
            "eval_return_mean": float(np.mean(returns)), "eval_return_std": float(np.std(returns))}


def _parse_sets(pairs: list[str]) -> dict:
    """``KEY=VALUE`` overrides for dsact's config (values parsed as JSON, else strings)."""
    out = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value
    return out


def run_dsact(env_id: str, protocol: str, seed: int, budget_s: float, every: int,
              run_dir: Path, overrides: dict | None = None, name: str | None = None,
              max_steps: int = 10**12):
    from dsact.config import build_config
    from dsact.training.lifecycle import start_run

    spi = PROTOCOL_PRESETS[protocol]["samples_per_iteration"]
    if every % spi:
        raise SystemExit(f"--eval-every-steps must be a multiple of {spi} for dsact-{protocol}")
    # The trainer's own evaluation is off (eval_every beyond any budget): this script evaluates
    # every run itself, on the same start states at the same env steps.
    cfg = build_config(env_id=env_id, protocol=protocol, seed=seed, iterations=10**9,
                       eval_every=10**9, progress=False, tensorboard=False, checkpoint_every=0,
                       **(overrides or {}))
    trainer = start_run(cfg, run_dir, overwrite=True)  # a rerun replaces it
    evaluator, rows, eval_s = _evaluator(env_id, seed), [], 0.0

    def evaluate(env_steps: int, train_wall: float) -> None:
        nonlocal eval_s
        t = time.perf_counter()
        rows.append(_row(env_steps, train_wall, evaluator.run(trainer.predict, index=env_steps)))
        eval_s += time.perf_counter() - t
        print(f"  {name or 'dsact-' + protocol} s{seed}: {env_steps} steps, {train_wall:.0f} s,"
              f" return {rows[-1]['eval_return_mean']:.1f}", flush=True)

    start = time.perf_counter()
    trainer.warmup()
    warm_s, warm_steps = time.perf_counter() - start, trainer.env_steps
    for k in range(every, warm_steps + 1, every):  # the initial policy acts until the first update
        evaluate(k, warm_s * k / warm_steps)

    def callback(info):
        wall = time.perf_counter() - start - eval_s
        if info["env_steps"] % every == 0:
            evaluate(info["env_steps"], wall)
        return wall < budget_s and info["env_steps"] < max_steps

    trainer.run(10**9, callback)
    trainer.close()
    return rows or [_unevaluated(trainer.env_steps, budget_s)]


def package_version(run: str) -> str:
    """``"<package> <version>"`` of what a run measures (dsact for its presets)."""
    from importlib.metadata import PackageNotFoundError, version

    package = PEERS[run][0] if run in PEERS else "dsact"
    try:
        return f"{package} {version(package)}"
    except PackageNotFoundError:
        return f"{package} (not installed)"


def zoo_settings(run: str, env_id: str) -> tuple[dict, int | None]:
    """``(keyword arguments, n_timesteps)`` of a discrete peer's RL Zoo entry for ``env_id``
    (none for the other peers); refused for a task the zoo has no tuned entry for."""
    if run not in ZOO:
        return {}, None
    if env_id not in ZOO[run]:
        raise SystemExit(f"{run} has RL Zoo settings for {', '.join(ZOO[run])}; not {env_id}")
    kwargs = dict(ZOO[run][env_id])
    n = kwargs.pop("n_timesteps")
    policy = dict(kwargs.get("policy_kwargs", {}))
    if policy.get("features_extractor_class") == "minatar-conv":
        import torch
        policy.update(features_extractor_class=_minatar_conv(),
                      optimizer_class={"rmsprop": torch.optim.RMSprop}[policy["optimizer_class"]])
        kwargs["policy_kwargs"] = policy
    lr = kwargs.get("learning_rate")
    if isinstance(lr, tuple):  # the zoo's lin_X: X times the progress remaining
        kwargs["learning_rate"] = lambda remaining, x=lr[1]: remaining * x
    return kwargs, n


def peer_model(run: str, env, seed: int, env_id: str = ""):
    """The peer's model on ``env``, with its library's defaults (plus ``PEERS``' keywords and,
    for DQN and QR-DQN, the RL Zoo's settings for ``env_id``)."""
    import importlib

    package, cls, kwargs = PEERS[run]
    module = importlib.import_module({"stable-baselines3": "stable_baselines3",
                                      "sbx-rl": "sbx", "sb3-contrib": "sb3_contrib"}[package])
    zoo, _ = zoo_settings(run, env_id)
    policy = zoo.pop("policy", "MlpPolicy")
    return getattr(module, cls)(policy, env, seed=seed, verbose=0, **kwargs, **zoo)


def run_peer(run: str, env_id: str, seed: int, budget_s: float, every: int,
             max_steps: int = 10**12):
    """A peer's run (SB3 or SBX, both on SB3's ``learn`` loop and callbacks), evaluated like
    dsact's every ``every`` env steps."""
    import gymnasium as gym
    from stable_baselines3.common.callbacks import BaseCallback

    from dsact.envs.tasks import register_tasks
    register_tasks()  # the dsact/ ids (MinAtar's)
    evaluator = _evaluator(env_id, seed)
    model = peer_model(run, gym.make(env_id), seed, env_id)
    # the zoo's schedules are fractions of its budget; the other peers have none
    total = zoo_settings(run, env_id)[1] or 10**9
    rows = []

    class Budget(BaseCallback):
        def _on_training_start(self):
            self.start, self.eval_s = time.perf_counter(), 0.0

        def _on_step(self):
            if self.num_timesteps % every == 0:
                t = time.perf_counter()
                returns = evaluator.run(lambda obs: model.predict(obs, deterministic=True)[0],
                                        index=self.num_timesteps)
                rows.append(_row(self.num_timesteps, t - self.start - self.eval_s, returns))
                self.eval_s += time.perf_counter() - t
                print(f"  {run} s{seed}: {self.num_timesteps} steps,"
                      f" {rows[-1]['train_wall_s']:.0f} s, return {returns.mean():.1f}", flush=True)
            return (time.perf_counter() - self.start - self.eval_s < budget_s
                    and self.num_timesteps < max_steps)

    model.learn(total_timesteps=total, callback=Budget())
    return rows or [_unevaluated(model.num_timesteps, budget_s)]


def _unevaluated(env_steps: int, budget_s: float) -> dict:
    """The one row of a run that reached no evaluation within its budget: the env steps it
    did, no return (NaN)."""
    return {"env_steps": int(env_steps), "train_wall_s": round(budget_s, 2),
            "eval_return_mean": math.nan, "eval_return_std": math.nan}


def random_policy_rows(env_id: str, seed: int, every: int) -> list[dict]:
    """The uniform-random policy on the start states of the first five evaluations."""
    from dsact.envs import make_env
    space = make_env(env_id).action_space
    rng, evaluator = np.random.default_rng(seed), _evaluator(env_id, seed)
    if hasattr(space, "n"):  # Discrete: uniform action indices
        act = lambda obs: rng.integers(0, space.n, len(obs))  # noqa: E731
    else:
        act = lambda obs: rng.uniform(space.low, space.high, (len(obs), *space.shape))  # noqa: E731
    returns = np.concatenate([evaluator.run(act, index=k * every) for k in range(1, 6)])
    return [{"run": RANDOM, "seed": seed, **_row(0, 0.0, returns)}]


def _one(args) -> None:
    """Child process: one run, rows as JSON on the last line of stdout."""
    budget = args.minutes * 60
    if args.one in PEERS:
        rows = run_peer(args.one, args.env, args.seed, budget, args.eval_every_steps,
                        args.env_steps)
    else:
        protocol = args.one.removeprefix("dsact-")
        label = (args.label or args.one).removeprefix("dsact-")
        run_dir = Path(args.runs_dir) / f"peers_{file_name(args.env)}" / f"{label}-s{args.seed}"
        rows = run_dsact(args.env, protocol, args.seed, budget, args.eval_every_steps, run_dir,
                         _parse_sets(args.set), args.label, args.env_steps)
    print("ROWS " + json.dumps(rows), flush=True)


# --- the summary -------------------------------------------------------------------------------

def by_run(rows: list[dict]) -> dict[str, dict[int, list[dict]]]:
    """rows -> {run: {seed: rows in env-step order}}, runs in the order of RUNS."""
    out: dict[str, dict[int, list[dict]]] = {}
    order = {name: i for i, name in enumerate((RANDOM,) + RUNS)}
    for r in sorted(rows, key=lambda r: order.get(r["run"], len(order))):
        out.setdefault(r["run"], {}).setdefault(int(r["seed"]), []).append(r)
    for seeds in out.values():
        for s in seeds.values():
            s.sort(key=lambda r: r["env_steps"])
    return out


def first_reaching(rows: list[dict], target: float) -> dict | None:
    return next((r for r in rows if r["eval_return_mean"] >= target), None)


def row_at_wall(rows: list[dict], t: float) -> dict | None:
    """The newest evaluation done by training second ``t`` (None before any)."""
    done = [r for r in rows if r["train_wall_s"] <= t]
    return done[-1] if done else None


def at_wall(rows: list[dict], t: float) -> float | None:
    row = row_at_wall(rows, t)
    return None if row is None else row["eval_return_mean"]


def area_above(rows: list[dict], base: float, upto: int) -> float:
    """Area between the curve and ``base`` against env steps, up to ``upto`` (trapezoids
    from the first evaluation; every run is evaluated at the same env steps)."""
    pts = [(r["env_steps"], r["eval_return_mean"] - base) for r in rows if r["env_steps"] <= upto]
    return float(sum((x1 - x0) * (y0 + y1) / 2 for (x0, y0), (x1, y1) in zip(pts, pts[1:])))


def common_limits(runs: dict[str, dict[int, list[dict]]]) -> tuple[int, float, float]:
    """The env steps every run and seed reached, and the training-seconds window all cover."""
    curves = [rows for name, seeds in runs.items() if name != RANDOM for rows in seeds.values()]
    steps = min(rows[-1]["env_steps"] for rows in curves)
    t0 = max(rows[0]["train_wall_s"] for rows in curves)
    t1 = min(rows[-1]["train_wall_s"] for rows in curves)
    return steps, t0, t1


def _standard_error(rows: list[dict]) -> float:
    """Standard error of a mean over seeds of evaluation means, from the episodes' spread."""
    return math.sqrt(np.mean([r["eval_return_std"] ** 2 for r in rows]) / EVAL_EPISODES
                     / len(rows))


def ahead_counts(runs, name: str, upto: int, t0: float, t1: float, n_wall: int = 40,
                 reference: str = SB3):
    """Evaluation points where ``name``'s mean over seeds is at or above ``reference``'s, at
    each common env-step point and at ``n_wall`` times in [t0, t1]: each (ahead, total, worst
    gap, behind by more than twice the standard error of the difference, the evaluation
    episodes' own noise)."""
    mine, ref = runs[name], runs[reference]
    seeds = sorted(set(mine) & set(ref))

    def count(get, points):
        gaps, clearly = [], 0
        for p in points:
            a = [get(mine[s], p) for s in seeds]
            b = [get(ref[s], p) for s in seeds]
            if None in a or None in b:
                continue
            gaps.append(float(np.mean([r["eval_return_mean"] for r in a])
                              - np.mean([r["eval_return_mean"] for r in b])))
            clearly += gaps[-1] < -2 * math.hypot(_standard_error(a), _standard_error(b))
        return sum(g >= 0 for g in gaps), len(gaps), min(gaps) if gaps else math.nan, clearly

    def at_step(rows, k):
        return next((r for r in rows if r["env_steps"] == k), None)

    steps = sorted({r["env_steps"] for s in seeds for r in ref[s] if r["env_steps"] <= upto})
    return (count(at_step, steps),
            count(row_at_wall, np.linspace(t0, t1, n_wall) if t1 > t0 else []))


def summarise(rows: list[dict], target: float | None, reference: str = SB3) -> list[str]:
    """One line per run, each figure the mean over seeds with [min, max]: the return at the
    env steps all runs reached and at the training seconds all reached, env steps and seconds
    to ``target``; against ``reference`` on the same seed: its env steps and seconds to
    ``target`` over the run's (> 1: the run is faster), the area above the random policy
    against env steps over the reference's (> 1: ahead; none where the reference's area is not
    positive on some seed), and at how many evaluation points the run's mean is at or above the
    reference's, at equal env steps and at equal training seconds (with the worst gap, and how
    many points are behind by more than twice the standard error the evaluation episodes'
    spread gives the difference: "beyond noise"); the most CPU time the hypervisor took in a
    seed's run (flagged ``!`` above 5%) and the package measured."""
    rows, unevaluated = split_unevaluated(rows)
    runs = by_run(rows)
    base = {s: r[0]["eval_return_mean"] for s, r in runs.pop(RANDOM, {}).items()}
    if not runs:
        return ["no runs"] + _unevaluated_lines(unevaluated)
    upto, t0, t1 = common_limits(runs)
    tgt, R = ("--" if target is None else f"{target:g}"), reference
    lines = [f"| run | seeds | env steps done | return at {upto} env steps | return at {t1:.0f} s"
             f" | env steps to {tgt} | seconds to {tgt} | {R}'s env steps to {tgt} / run's"
             f" | {R}'s seconds to {tgt} / run's | area above random vs {R}"
             f" | at or above {R} (env steps) | at or above {R} (seconds) | stolen | package |",
             "|" + "---|" * 14]
    ref = runs.get(reference, {})
    for name, seeds in runs.items():
        ordered = [seeds[s] for s in sorted(seeds)]
        done = mean_range([r[-1]["env_steps"] for r in ordered], "{:.0f}")
        at_s = mean_range([next(x["eval_return_mean"] for x in r if x["env_steps"] == upto)
                        for r in ordered if any(x["env_steps"] == upto for x in r)], "{:.1f}")
        at_t = mean_range([v for v in (at_wall(r, t1) for r in ordered) if v is not None], "{:.1f}")
        hits = {s: first_reaching(seeds[s], target) for s in seeds} if target is not None else {}
        reached = {s: h for s, h in hits.items() if h is not None}
        note = "" if len(reached) == len(seeds) else f" ({len(reached)}/{len(seeds)} reached)"
        to_s = (mean_range([h["env_steps"] for h in reached.values()], "{:.0f}") + note
                if target is not None else "--")
        to_t = (mean_range([h["train_wall_s"] for h in reached.values()], "{:.0f}") + note
                if target is not None else "--")
        ratio_s = ratio_t = area = ahead_s = ahead_t = "--"
        if name != reference and ref:
            paired = [s for s in seeds if s in ref]
            if target is not None:
                both = [(first_reaching(ref[s], target), reached[s]) for s in paired
                        if s in reached and first_reaching(ref[s], target) is not None]
                ratio_s = mean_range([a["env_steps"] / b["env_steps"] for a, b in both], "{:.2f}")
                ratio_t = mean_range([a["train_wall_s"] / max(b["train_wall_s"], 1e-9)
                                   for a, b in both], "{:.2f}")
            if all(s in base for s in paired):
                ref_area = {s: area_above(ref[s], base[s], upto) for s in paired}
                below = sum(a <= 0 for a in ref_area.values())
                # a ratio to an area at or below the random policy's has no meaning
                area = (f"-- ({R} not above random on {below}/{len(paired)} seeds)" if below
                        else mean_range([area_above(seeds[s], base[s], upto) / ref_area[s]
                                         for s in paired], "{:.2f}"))
            ahead_s, ahead_t = (_ahead_text(c) for c in
                                ahead_counts(runs, name, upto, t0, t1, reference=reference))
        lines.append(f"| {name} | {len(seeds)} | {done} | {at_s} | {at_t} | {to_s} | {to_t} |"
                     f" {ratio_s} | {ratio_t} | {area} | {ahead_s} | {ahead_t} |"
                     f" {_stolen_text(ordered)} | {_packages(ordered)} |")
    if base:
        lines.append("")
        lines.append(f"Random policy (same start states): {mean_range(list(base.values()), '{:.1f}')}.")
    return lines + _unevaluated_lines(unevaluated)


def split_unevaluated(rows: list[dict]) -> tuple[list[dict], dict[str, dict[int, int]]]:
    """``rows`` without the runs that reached no evaluation in their budget (their one row
    has no return), and those runs' env steps done: ``{run: {seed: env_steps}}``."""
    empty = {(r["run"], r["seed"]): r["env_steps"] for r in rows
             if r["run"] != RANDOM and not math.isfinite(r["eval_return_mean"])}
    out: dict[str, dict[int, int]] = {}
    for (run, seed), steps in empty.items():
        out.setdefault(run, {})[seed] = steps
    return [r for r in rows if (r["run"], r["seed"]) not in empty], out


def _unevaluated_lines(unevaluated: dict[str, dict[int, int]]) -> list[str]:
    if not unevaluated:
        return []
    parts = [f"{run} (seeds {', '.join(map(str, sorted(seeds)))}: "
             f"{mean_range(list(seeds.values()), '{:.0f}')} env steps done)"
             for run, seeds in unevaluated.items()]
    return ["", "No evaluation within the budget (the first evaluation point was not reached):"
            f" {'; '.join(parts)}."]


def versus(rows: list[dict]) -> list[str]:
    """Each dsact preset against each peer: at how many evaluation points its mean over the
    seeds both ran is at or above the peer's, at equal env steps and at equal training
    seconds (the points both runs cover, so a short run limits only its own pairs; worst gap;
    points behind beyond noise)."""
    runs = by_run(split_unevaluated(rows)[0])
    runs.pop(RANDOM, None)
    mine = [n for n in runs if is_dsact(n)]
    peers = [n for n in runs if not is_dsact(n)]
    if not mine or not peers:
        return []
    lines = ["| dsact preset | peer | at or above (env steps) | at or above (seconds) |",
             "|---|---|---|---|"]
    for name in mine:
        for peer in peers:
            upto, t0, t1 = common_limits({name: runs[name], peer: runs[peer]})
            at_s, at_t = ahead_counts(runs, name, upto, t0, t1, reference=peer)
            lines.append(f"| {name} | {peer} | {_ahead_text(at_s)} | {_ahead_text(at_t)} |")
    return lines


def _ahead_text(counts) -> str:
    ahead, total, worst, clearly = counts
    return f"{ahead}/{total} (worst {worst:+.1f}; {clearly} beyond noise)" if total else "--"


def _stolen_text(curves: list[list[dict]]) -> str:
    stolen = [r[0].get("steal_fraction", math.nan) for r in curves]
    stolen = [x for x in stolen if x is not None and math.isfinite(x)]
    if not stolen:
        return "--"
    worst = max(stolen)
    return f"{100 * worst:.0f}%" + (" !" if worst > STEAL_LIMIT else "")


def _packages(curves: list[list[dict]]) -> str:
    return ", ".join(sorted({r[0].get("package") or "--" for r in curves}))


def plot(rows: list[dict], env_id: str, path: Path, minutes: float, target: float | None) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = by_run(split_unevaluated(rows)[0])
    base = [r[0]["eval_return_mean"] for r in runs.pop(RANDOM, {}).values()]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for name, seeds in runs.items():
        curves = list(seeds.values())
        steps = sorted(set.intersection(*({r["env_steps"] for r in c} for c in curves)))
        ys = np.array([[next(r["eval_return_mean"] for r in c if r["env_steps"] == k)
                        for k in steps] for c in curves])
        line, = axes[0].plot(steps, ys.mean(0), label=f"{name} ({len(curves)} seeds)")
        axes[0].fill_between(steps, ys.min(0), ys.max(0), color=line.get_color(), alpha=0.2)
        t0 = max(c[0]["train_wall_s"] for c in curves)
        ts = np.linspace(t0, min(c[-1]["train_wall_s"] for c in curves), 200)
        ws = np.array([[at_wall(c, t) for t in ts] for c in curves], dtype=float)
        axes[1].plot(ts, ws.mean(0), color=line.get_color())
        axes[1].fill_between(ts, ws.min(0), ws.max(0), color=line.get_color(), alpha=0.2)
    for ax in axes:
        if base:
            ax.axhline(float(np.mean(base)), color="grey", ls="--", lw=1, label="random policy")
        if target is not None:
            ax.axhline(target, color="grey", ls=":", lw=1, label=f"target {target:g}")
        ax.set_ylabel("evaluation return (10 episodes)")
        ax.grid(alpha=0.3)
    axes[0].set_xlabel("environment steps (log scale)")
    axes[0].set_xscale("log")
    axes[1].set_xlabel("training wall-clock seconds (evaluation excluded)")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{env_id}: dsact DSAC-T and its peers, {minutes:g} min per run, one process at"
                 " a time (mean over seeds, band: min to max)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def read_rows(path: Path) -> list[dict]:
    """The CSV's rows; files written before ``seed`` existed were single-seed runs of seed 1,
    and files before ``steal_fraction`` and ``package`` leave those unknown (NaN, empty)."""
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [{"run": r["run"], "seed": int(r.get("seed") or 1),
                 "env_steps": int(r["env_steps"]), "train_wall_s": float(r["train_wall_s"]),
                 "eval_return_mean": float(r["eval_return_mean"] or "nan"),
                 "eval_return_std": float(r["eval_return_std"] or "nan"),
                 "steal_fraction": float(r.get("steal_fraction") or "nan"),
                 "package": r.get("package") or ""} for r in csv.DictReader(f)]


def _cell(value):
    """A CSV cell: an unknown figure (NaN) is written empty."""
    return "" if isinstance(value, float) and math.isnan(value) else value


def merge_rows(rows: list[dict], others: list[list[dict]]) -> list[dict]:
    """``rows`` with the rows of ``others`` (earlier files first) joined: a (run, seed)
    present in a later source replaces that run and seed of the earlier ones."""
    out: list[dict] = []
    for source in [*others, rows]:
        mine = {(r["run"], r["seed"]) for r in source}
        out = [r for r in out if (r["run"], r["seed"]) not in mine] + list(source)
    return out


def write_outputs(rows: list[dict], stem: Path, env_id: str, minutes: float,
                  target: float | None, reference: str = SB3) -> str:
    order = {name: i for i, name in enumerate((RANDOM,) + RUNS)}
    rows = sorted(rows, key=lambda r: (order.get(r["run"], len(order)), r["run"], r["seed"],
                                       r["env_steps"]))
    tmp = stem.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, FIELDS)
        w.writeheader()
        w.writerows({k: _cell(r.get(k, "")) for k in FIELDS} for r in rows)
    os.replace(tmp, f"{stem}.csv")
    text = "\n".join(summarise(rows, target, reference) + [""] + versus(rows))
    Path(f"{stem}.md").write_text(text.rstrip() + "\n")
    if any(r["run"] != RANDOM for r in rows):
        plot(rows, env_id, Path(f"{stem}.png"), minutes, target)
    return text


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Pendulum-v1",
                   help="a gymnasium env id or a task of the suite (e.g. Ant: its env id)")
    p.add_argument("--minutes", type=float, default=5.0, help="training budget per run")
    p.add_argument("--env-steps", type=int, default=10**12,
                   help="also stop each run after this many env steps (default: no limit)")
    p.add_argument("--eval-every-steps", type=int, default=2000)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--out", default="runs/peers",
                   help="where the CSV, PNG and table go (the shipped ones: docs/benchmarks)")
    p.add_argument("--runs-dir", default="runs",
                   help="where the dsact runs' directories go (RUNS_DIR/peers_<env>/<preset>-s<seed>)")
    p.add_argument("--runs", nargs="+", default=None, choices=RUNS,
                   help="the runs to measure (default: all); with --summarise-only, the runs"
                        " the table and figure show (default: every run of the CSV)")
    p.add_argument("--target", type=float, default=None,
                   help="a return to report env steps / seconds to (e.g. -200 for Pendulum)")
    p.add_argument("--reference", default=SB3, choices=RUNS,
                   help="the run the table's ratios and counts compare each run with")
    p.add_argument("--summarise-only", action="store_true",
                   help="re-read OUT/peers_<env>.csv and rewrite the table and figure")
    p.add_argument("--merge", type=Path, nargs="+", default=[], metavar="CSV",
                   help="CSVs of this benchmark written elsewhere (same env and protocol): their"
                        " rows join the results; a run and seed of OUT's CSV replaces theirs")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="dsact config overrides for the dsact runs (e.g. warmup=1000)")
    p.add_argument("--label", default=None, metavar="NAME",
                   help="the name the dsact run goes by in the CSV and tables, for a variant"
                        " that --set makes of a preset (dsact-sample-efficient+layernorm);"
                        " with one dsact run in --runs")
    p.add_argument("--fresh", action="store_true",
                   help="start a new CSV (default: keep the rows of the runs and seeds not rerun)")
    p.add_argument("--cold-compile", action="store_true",
                   help="dsact runs without its compilation cache (each compiles as a first"
                        " run would); by default a run loads what an earlier run compiled")
    p.add_argument("--one", choices=RUNS, help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=1, help=argparse.SUPPRESS)  # the child's
    args = p.parse_args()
    shown, args.runs = args.runs, args.runs or list(RUNS)
    args.env = env_id_of(args.env)
    if args.minutes <= 0 or args.eval_every_steps < 20 or args.env_steps < 1:
        p.error("--minutes and --env-steps must be positive and --eval-every-steps at least 20")
    if args.one:
        return _one(args)
    labelled = [n for n in args.runs if is_dsact(n)]
    if args.label is not None and (len(labelled) != 1 or not args.label.startswith(
            labelled[0] + "+")):
        p.error("--label needs exactly one dsact run in --runs and must read"
                " <that run>+<variant>, e.g. dsact-sample-efficient+layernorm")
    if not args.summarise_only:
        import importlib.util
        for package, module in (("stable-baselines3", "stable_baselines3"), ("sbx-rl", "sbx"),
                                ("sb3-contrib", "sb3_contrib")):
            needed = [n for n in args.runs if n in PEERS and PEERS[n][0] == package]
            if needed and importlib.util.find_spec(module) is None:
                p.error(f"{package} is not installed (for {', '.join(needed)}):"
                        " pip install -e '.[bench]'")
    for path in args.merge:
        if not path.is_file():
            p.error(f"--merge: {path} is not a file")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"peers_{file_name(args.env)}"
    rows = [] if args.fresh else read_rows(Path(f"{stem}.csv"))
    rows = merge_rows(rows, [read_rows(path) for path in args.merge])
    if args.summarise_only and shown:
        rows = [r for r in rows if r["run"] in shown or r["run"] == RANDOM]
    todo = [] if args.summarise_only else [(s, n) for s in args.seeds for n in args.runs]
    for seed in sorted({s for s, _ in todo}):
        if not any(r["run"] == RANDOM and r["seed"] == seed for r in rows):
            rows += random_policy_rows(args.env, seed, args.eval_every_steps)
    for seed, one in todo:
        name = args.label if args.label and is_dsact(one) else one
        print(f"{name} seed {seed} on {args.env}, {args.minutes:g} min", flush=True)
        cmd = [sys.executable, __file__, "--one", one, "--env", args.env, "--minutes",
               str(args.minutes), "--eval-every-steps", str(args.eval_every_steps),
               "--seed", str(seed), "--out", str(out), "--runs-dir", args.runs_dir,
               "--env-steps", str(args.env_steps),
               "--label", name, "--set", *args.set]
        env = {**os.environ, "MPLBACKEND": "Agg"}
        if args.cold_compile:
            env["DSACT_COMPILATION_CACHE"] = "off"
        ticks = cpu_ticks()
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, env=env)
        stolen = steal_fraction(ticks, cpu_ticks())
        lines = proc.stdout.splitlines()
        for line in lines:
            if not line.startswith("ROWS "):
                print(line)
        if proc.returncode != 0 or not lines or not lines[-1].startswith("ROWS "):
            raise SystemExit(f"{name} seed {seed} failed (exit {proc.returncode}); the rows"
                             f" measured before it are in {stem}.csv")
        rows = [r for r in rows if (r["run"], r["seed"]) != (name, seed)]
        rows += [{"run": name, "seed": seed, **r, "package": package_version(name),
                  "steal_fraction": math.nan if stolen is None else stolen}
                 for r in json.loads(lines[-1][5:])]
        if stolen is not None and stolen > STEAL_LIMIT:
            print(f"note: the hypervisor took {100 * stolen:.0f}% of the CPU during {name} seed"
                  f" {seed}; rerun it (--runs {one} --seeds {seed}) on a quieter machine")
        write_outputs(rows, stem, args.env, args.minutes, args.target, args.reference)
    print(write_outputs(rows, stem, args.env, args.minutes, args.target, args.reference))
    print(f"wrote {stem}.csv, {stem}.png, {stem}.md")


if __name__ == "__main__":
    main()
