"""A trained policy for inference, on its own: observations in, actions out.

:class:`Policy` is what ``DSACT.policy`` returns, what :func:`load_policy` reads from a run's
``policy_final.msgpack`` / ``policy_best.msgpack`` and what the trainer writes there. It holds
the actor's parameters, the env's spaces and the config; nothing of the training state.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import numpy as np

from .. import registry
from ..runs import serialization
from ..config import Config, config_from_dict
from ..envs import EnvSpec
from .runtime import ObservationError, check_action, check_finite
from ..runs.serialization import FileFormatError


class Policy:
    """``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)``
    as Stable-Baselines3 has it (``state`` is passed through: the policy is not recurrent),
    and ``policy(obs) -> action``. ``obs``: one observation or a batch.

    ``actor_params``: the parameters, or a function returning the current ones (a model's
    policy follows its training that way)."""

    def __init__(self, algo, actor_params, spec: EnvSpec, meta: dict[str, Any],
                 key: jax.Array | None = None):
        self.algo, self.spec, self.meta = algo, spec, dict(meta)
        self._params = actor_params
        self._key = jax.random.PRNGKey(0) if key is None else key
        self._calls = 0  # folded into the key: each stochastic call draws fresh noise
        self._fns: dict[bool, Any] = {}

    @property
    def actor(self):
        """The actor's parameters (a pytree of arrays)."""
        return self._params() if callable(self._params) else self._params

    @property
    def config(self) -> Config:
        return config_from_dict(self.meta["config"])

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        obs = check_obs(obs, self.spec)
        single = obs.ndim == len(self.spec.obs_shape)
        if deterministic not in self._fns:
            self._fns[deterministic] = self.algo.make_act_fn(bool(deterministic))
        self._calls += 1
        out = np.asarray(self._fns[deterministic](
            self.actor, obs[None] if single else obs, self._key, self._calls))
        check_action(out)
        if self.spec.discrete:  # the action index, as the env's Discrete space takes it
            out = np.rint(out[..., 0]).astype(np.int64)
        return (out[0] if single else out), state

    def __call__(self, obs) -> np.ndarray:
        return self.predict(obs)[0]

    def save(self, path: str | Path) -> Path:
        """Write the policy file (msgpack with a checksum, atomically; no pickle)."""
        arrays = serialization.flatten_pytree(jax.device_get(self.actor), "actor/")
        serialization.save_arrays(path, arrays, {**self.meta, "kind": "policy"})
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> "Policy":
        """A policy file, or the policy of a run's full-state checkpoint
        (``checkpoints/ckpt_*.msgpack``: its actor as the run would have saved it then), so
        a run's checkpoints can be compared as policies (e.g. ``dsact robot eval CKPT``)."""
        arrays, meta = serialization.load_arrays(path)
        if meta.get("kind") not in ("policy", "checkpoint"):
            raise FileFormatError(f"{path}: not a dsact policy file (kind={meta.get('kind')!r})")
        cfg = config_from_dict(meta["config"])
        spec = EnvSpec.from_dict(meta["env"])
        algo = registry.algorithm_for_run(cfg, spec)
        if meta["kind"] == "checkpoint":
            template = jax.eval_shape(algo.init, jax.random.PRNGKey(0))
            state = serialization.unflatten_like(template, arrays, "state/", str(path))
            return cls(algo, algo.policy_actor(state), spec,
                       {"kind": "policy", "config": meta["config"], "env": meta["env"],
                        "iteration": meta["iteration"], "env_steps": meta.get("env_steps"),
                        "checkpoint": str(path)})
        # the saved actor is the plain one (statistics folded in, see algo.policy_actor)
        template = jax.eval_shape(lambda k: algo.policy_actor(algo.init(k)),
                                  jax.random.PRNGKey(0))
        actor = serialization.unflatten_like(template, arrays, "actor/", str(path))
        return cls(algo, actor, spec, meta)


def load_policy(path: str | Path) -> tuple[Policy, dict[str, Any]]:
    """A saved policy as ``(policy, meta)``; ``policy(obs)`` gives deterministic actions."""
    policy = Policy.load(path)
    return policy, policy.meta


def check_obs(obs, spec: EnvSpec) -> np.ndarray:
    """``obs`` as float32 of the env's shape, or a batch of them, else an
    :class:`~dsact.policy.runtime.ObservationError` (a ValueError) that says what the policy expects.
    NaN and infinite values are refused, as training refuses them, and so are values beyond
    :data:`~dsact.policy.runtime.OBS_LIMIT`: an action computed from them would be NaN or arbitrary."""
    try:
        a = np.asarray(obs, np.float32)
    except (TypeError, ValueError):
        raise ObservationError(f"observation must be an array of numbers; got"
                               f" {type(obs).__name__}") from None
    shape = tuple(spec.obs_shape)
    if a.shape[-len(shape):] != shape or a.ndim not in (len(shape), len(shape) + 1):
        want = ", ".join(map(str, shape))
        raise ObservationError(f"observation has shape {a.shape}; this policy ({spec.env_id})"
                               f" expects {shape} or (n, {want})")
    check_finite(a)
    return a
