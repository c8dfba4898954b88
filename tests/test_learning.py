"""Every registered algorithm learns a cheap task, as SB3's identity tests check:
the 1-D point task of conftest.py, where the untrained policy (mean action ~0) scores about
-13 and the uniform-random one about -26; a policy that steers to 0 scores about -1. The
threshold, -5, is out of reach of both; measured here, each algorithm ends between -0.2 and
-1.5 at these budgets (seed 0)."""

import gymnasium as gym
import numpy as np
import pytest

from dsact import DSACT, registry

THRESHOLD = -5.0
OFF_POLICY_ITERATIONS = 600   # sample-efficient protocol: 500 warm-up + 600 env steps
ON_POLICY_STEPS = {"ppo": 8000, "trpo": 4000}


def _baseline(policy, episodes=10):
    env = gym.make("dsact-test/Point-v0")
    rng = np.random.default_rng(0)
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=1000 + k)
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(policy(obs, rng))
            total += r
            done = term or trunc
        returns.append(total)
    return float(np.mean(returns))


def test_the_threshold_is_out_of_reach_without_learning():
    random = _baseline(lambda obs, rng: rng.uniform(-1, 1, 1))
    still = _baseline(lambda obs, rng: np.zeros(1))  # what an untrained tanh-Gaussian does
    assert random < THRESHOLD - 10 and still < THRESHOLD - 5, (random, still)


CASES = [(name, {}) for name in registry.ALGORITHMS] + [
    ("dsac-t", dict(host_acting=False, updates_per_iteration=2)),  # device acting, k = 2
    ("dsac-t", dict(critic_norm="layernorm")), ("sac", dict(critic_norm="layernorm")),
    ("dsac-t", dict(critic_network="simba", critic_width=64, critic_blocks=1)),
    ("sac", dict(actor_network="simba", actor_width=64, actor_blocks=1)),
    ("dsac-t", dict(obs_norm=True)),
    # CrossQ's form: batch renormalisation (corrections on after 300 of the 600 updates),
    # no target networks, Adam beta1 0.5
    *((n, dict(critic_norm="batchrenorm", renorm_warmup=300, target_networks=False,
               adam_beta1=0.5)) for n in ("dsac-t", "sac")),
    # and SBX's CrossQ actor: batch renormalisation in the actor too
    ("dsac-t", dict(critic_norm="batchrenorm", actor_norm="batchrenorm", renorm_warmup=300,
                    target_networks=False, adam_beta1=0.5)),
]
IDS = [n + ("-crossq-actor" if e.get("actor_norm") else "-crossq"
            if e.get("critic_norm") == "batchrenorm" else "-layernorm"
            if e.get("critic_norm") else "-simba" if e.get("critic_network")
            else "-simba-actor" if e.get("actor_network")
            else "-obsnorm" if e.get("obs_norm") else "-device-k2" if e else "")
       for n, e in CASES]


@pytest.mark.slow
@pytest.mark.parametrize("name,extra", CASES, ids=IDS)
def test_each_algorithm_learns_the_point_task(tmp_path, name, extra):
    spec = registry.get(name)
    hp = dict(hidden_sizes=(64, 64), critic_lr=1e-3, eval_episodes=10, progress=False,
              tensorboard=False, checkpoint_every=0, **extra)
    if name != "trpo":
        hp["actor_lr"] = 1e-3
    if spec.on_policy:
        hp.update(rollout_steps=400, batch_size=100 if name == "ppo" else 400)
        if name == "ppo":
            hp["ppo_epochs"] = 4
    else:
        hp.update(protocol="sample-efficient", warmup=500, batch_size=64,
                  eval_every=OFF_POLICY_ITERATIONS)
        if "alpha_lr" in {f for f in spec.config.__dataclass_fields__}:
            hp["alpha_lr"] = 1e-3
    model = DSACT("dsact-test/Point-v0", algo=name, seed=0, run_dir=tmp_path / "run", **hp)
    if spec.on_policy:
        model.learn(total_timesteps=ON_POLICY_STEPS[name])
    else:
        model.learn(iterations=OFF_POLICY_ITERATIONS)
    model.close()
    final = model.history[-1]["eval_return_mean"]
    assert final > THRESHOLD, (name, [round(r["eval_return_mean"], 2) for r in model.history])
