"""The Python API, in the style users know from Stable-Baselines3.

>>> model = DSACT("Pendulum-v1", seed=1, iterations=8000, eval_every=500)
>>> model.learn(8000)
>>> action = model.predict(obs)           # deterministic by default
>>> model.save("pendulum.dsact")
>>> model = DSACT.load("pendulum.dsact")
"""

from __future__ import annotations

import numbers
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import numpy as np

from . import rundir, serialization
from .config import Config, ConfigError, build_config
from .envs import EnvError, EnvSpec, env_spec, make_env
from .serialization import FileFormatError
from .train import Callback, Trainer, make_algorithm


class DSACT:
    """DSAC-T on one environment; through ``algo=``, DSACv1, the ablations and the baselines
    (``sac``, ``td3``, ``ddpg``, ``rac-sac``, ``ppo``, ``trpo``) with the same interface.

    ``env``: a gymnasium id or an env instance. ``eval_env``: optional env for evaluation
    (default: a fresh copy). ``run_dir``: where logs and policies go (default:
    ``<out>/<env>_<algo>_s<seed>_<time>``, unique); it must not hold another run unless
    ``overwrite=True``, which deletes that run first. ``**hyperparameters``: any field of
    :class:`dsact.config.RunConfig` or :class:`dsact.config.AlgoConfig`.
    """

    def __init__(self, env: str | gym.Env = "Pendulum-v1", *, eval_env: gym.Env | None = None,
                 run_dir: str | Path | None = None, overwrite: bool = False,
                 **hyperparameters: Any):
        if isinstance(env, gym.vector.VectorEnv):
            raise ConfigError(
                "DSACT takes a single env, not a gymnasium vector env; for several envs pass"
                " the env id with num_envs=N (e.g. DSACT('Pendulum-v1', num_envs=4,"
                " samples_per_iteration=20))")
        if isinstance(env, str):
            env_id, self._env = env, None
        else:
            env_id = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
            self._env = env
        self._eval_env = eval_env
        self.config: Config = build_config(env_id=env_id, **hyperparameters)
        self._run_dir = Path(run_dir) if run_dir is not None else None
        self._overwrite = bool(overwrite)
        self._trainer: Trainer | None = None
        self._algo = None
        self._state = None  # the algorithm's state pytree after load()
        self._loaded: dict[str, Any] | None = None  # counters of a loaded model
        self.spec: EnvSpec | None = None
        self._predict_calls = 0

    # --- training ---------------------------------------------------------------------------
    @property
    def run_dir(self) -> Path:
        if self._run_dir is None:
            rc = self.config.run
            name = rc.run_name or rundir.default_run_name(rc.env_id, rc.algo, rc.seed, Path(rc.out))
            self._run_dir = Path(rc.out) / name
        return self._run_dir

    def _get_trainer(self) -> Trainer:
        if self._trainer is None:
            self._trainer = Trainer(self.config, self.run_dir, self._env, self._eval_env,
                                    mode="overwrite" if self._overwrite else "new")
            if self._loaded is not None:  # continue from loaded parameters and counters
                self._trainer.adopt(self._state, **self._loaded)
            self._algo, self.spec = self._trainer.algo, self._trainer.spec
        return self._trainer

    def learn(self, iterations: int, callback: Callback | None = None) -> "DSACT":
        """Train for ``iterations`` more iterations; ``callback(info)`` is called after each
        iteration (``info`` has iteration, env_steps, and the evaluation row when one ran)
        and stops training by returning ``False``. After :meth:`load`, the iteration and
        env-step counters continue from the saved model's, in a new run directory."""
        if isinstance(iterations, bool) or not isinstance(iterations, numbers.Integral) \
                or iterations < 1:
            raise ConfigError(f"iterations must be a positive integer; got {iterations!r}")
        iterations = int(iterations)
        trainer = self._get_trainer()
        trainer.run(trainer.iteration + iterations, callback)
        self._state = trainer.state
        trainer.plot()
        return self

    @property
    def history(self) -> list[dict[str, float]]:
        """The evaluation rows (as in progress.csv) logged so far."""
        return [] if self._trainer is None else list(self._trainer.history)

    def close(self) -> None:
        if self._trainer is not None:
            self._trainer.close()

    # --- acting -----------------------------------------------------------------------------
    def predict(self, obs, deterministic: bool = True) -> np.ndarray:
        """Action(s) for one observation (obs_dim,) or a batch (n, obs_dim)."""
        if self._state is None and self._trainer is None:
            raise RuntimeError("the model has no parameters yet: call learn() or load() first")
        state = self._trainer.state if self._trainer is not None else self._state
        obs = _check_obs(obs, self.spec)
        single = obs.ndim == 1
        fn = self._act_fn(deterministic)
        self._predict_calls += 1
        out = np.asarray(fn(state.actor, obs[None] if single else obs, state.key, self._predict_calls))
        return out[0] if single else out

    def _act_fn(self, deterministic: bool):
        attr = "_act_det" if deterministic else "_act_sto"
        if not hasattr(self, attr):
            setattr(self, attr, self._algo.make_act_fn(deterministic))
        return getattr(self, attr)

    # --- files ------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the full training state (all networks, optimisers, alpha, b, omega, RNG) and
        the config to one msgpack file, atomically. The replay buffer is not included."""
        if self._trainer is None and self._state is None:
            raise RuntimeError("nothing to save: call learn() first")
        path = _check_file_target(path)
        state = self._trainer.state if self._trainer is not None else self._state
        if self._trainer is not None:
            counters = {"iteration": self._trainer.iteration, "env_steps": self._trainer.env_steps}
        else:
            counters = {k: (self._loaded or {}).get(k, 0) for k in ("iteration", "env_steps")}
        meta = {"kind": "model", "config": self.config.to_dict(), "env": self.spec.to_dict(),
                **counters}
        arrays = serialization.flatten_pytree(jax.device_get(state), "state/")
        serialization.save_arrays(path, arrays, meta)
        return path

    @classmethod
    def load(cls, path: str | Path, env: str | gym.Env | None = None, *,
             random_warmup: bool = False, **overrides) -> "DSACT":
        """Load a model written by :meth:`save`; ``env`` (an id or an instance with the same
        spaces) defaults to the saved env id. ``overrides`` may change run settings (e.g.
        ``out``, ``run_name``, ``run_dir``) for further learning; the network shapes must stay
        those of the file.

        :meth:`learn` then continues the saved run's iteration and env-step counters (and its
        policy-delay phase) in a **new** run directory (a fresh default name unless
        ``run_name``/``run_dir`` is given; never the saved run's, whose files stay as they
        are). The file holds no replay buffer; the uniform-random warm-up is skipped and the
        loaded policy collects the first minibatch, unless ``random_warmup=True``."""
        arrays, meta = serialization.load_arrays(path)
        if meta.get("kind") != "model":
            raise FileFormatError(f"{path}: not a dsact model file (kind={meta.get('kind')!r});"
                                  " policies from a run directory are loaded with load_policy()")
        cfg = Config.from_dict(meta["config"])
        spec = EnvSpec.from_dict(meta["env"])
        if env is not None:
            _check_same_spaces(spec, env, path)
        hyper = {**cfg.run.__dict__, **cfg.algo.__dict__, "run_name": None}
        hyper.pop("env_id")
        hyper.update(overrides)
        model = cls(env if env is not None else spec.env_id, **hyper)
        model.spec = spec
        model._algo = make_algorithm(model.config, spec)
        template = model._algo.init(jax.random.PRNGKey(0))
        model._state = serialization.unflatten_like(template, arrays, "state/", str(path))
        updates = int(np.asarray(model._state.step))
        model._loaded = {
            "iteration": int(meta.get("iteration", updates // cfg.run.updates_per_iteration)),
            "env_steps": int(meta.get("env_steps", 0)), "random_warmup": bool(random_warmup)}
        return model


def load_policy(path: str | Path):
    """A saved policy (``policy_final.msgpack`` / ``policy_best.msgpack``) as
    ``(act_fn, meta)``, where ``act_fn(obs_batch) -> deterministic actions``."""
    arrays, meta = serialization.load_arrays(path)
    if meta.get("kind") != "policy":
        raise FileFormatError(f"{path}: not a dsact policy file (kind={meta.get('kind')!r})")
    cfg = Config.from_dict(meta["config"])
    spec = EnvSpec.from_dict(meta["env"])
    algo = make_algorithm(cfg, spec)
    template = algo.init(jax.random.PRNGKey(0)).actor
    actor = serialization.unflatten_like(template, arrays, "actor/", str(path))
    det = algo.make_act_fn(deterministic=True)
    key = jax.random.PRNGKey(0)

    def act(obs):
        obs = _check_obs(obs, spec)
        out = np.asarray(det(actor, obs[None] if obs.ndim == 1 else obs, key, 0))
        return out[0] if obs.ndim == 1 else out
    return act, meta


def _check_obs(obs, spec: EnvSpec) -> np.ndarray:
    """``obs`` as float32 of shape (obs_dim,) or (n, obs_dim), else a ValueError that says
    what the policy expects."""
    try:
        a = np.asarray(obs, np.float32)
    except (TypeError, ValueError):
        raise ValueError(f"observation must be an array of numbers; got {type(obs).__name__}") from None
    if a.ndim not in (1, 2) or a.shape[-1] != spec.obs_dim:
        raise ValueError(f"observation has shape {a.shape}; this policy ({spec.env_id}) expects"
                         f" ({spec.obs_dim},) or (n, {spec.obs_dim})")
    return a


def _check_file_target(path) -> Path:
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"cannot save to {path}: it is a directory; give a file name,"
                          f" e.g. {path / 'model.dsact'}")
    if not path.parent.is_dir():
        raise ConfigError(f"cannot save to {path}: the directory {path.parent} does not exist;"
                          " create it first")
    return path


def _check_same_spaces(spec: EnvSpec, env, path) -> None:
    """The env passed to :meth:`DSACT.load` must have the saved model's spaces."""
    if isinstance(env, str):
        probe = make_env(env)
        spaces = (probe.observation_space, probe.action_space)
        probe.close()
    else:
        spaces = (env.observation_space, env.action_space)
    try:
        other = env_spec(spec.env_id, *spaces)
    except EnvError as exc:
        raise ConfigError(f"{path}: the env passed to load() cannot run this model: {exc}") from None
    if (other.obs_shape, other.act_low, other.act_high) != (spec.obs_shape, spec.act_low, spec.act_high):
        raise ConfigError(
            f"{path}: the model was trained on {spec.env_id} (observations {spec.obs_shape},"
            f" actions in [{list(spec.act_low)}, {list(spec.act_high)}]); the env passed to load()"
            f" has observations {other.obs_shape} and actions in [{list(other.act_low)},"
            f" {list(other.act_high)}]")
