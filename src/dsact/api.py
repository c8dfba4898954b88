"""The Python API, with Stable-Baselines3's surface.

>>> model = DSACT("Pendulum-v1", seed=1, eval_every=500)
>>> model.learn(total_timesteps=100_000)  # env steps, as SB3; or learn(iterations=8000)
>>> action, _ = model.predict(obs)        # deterministic by default
>>> model.save("pendulum.dsact")
>>> model = DSACT.load("pendulum.dsact")
"""

from __future__ import annotations

import numbers
from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import jax
import numpy as np

from . import registry
from .runs import rundir, serialization
from .config import Config, ConfigError, build_config, config_from_dict, with_settings
from .envs import EnvError, EnvSpec, env_spec, frozen_statistics, instance_wrappers, make_env
from .policy.jax_policy import Policy, load_policy
from .runs.serialization import FileFormatError
from .training import Callback, Hook, TrainerBase, as_callback
from .training.lifecycle import NEW, Fork, FromModel, New, Origin, resume_run, start_run

__all__ = ["DSACT", "Policy", "load_policy", "evaluate_policy"]


class DSACT:
    """DSAC-T on one environment; through ``algo=``, DSACv1, the ablations and the baselines
    (``sac``, ``td3``, ``ddpg``, ``rac-sac``, ``ppo``, ``trpo``; :mod:`dsact.registry`) with
    the same interface.

    ``env``: a gymnasium id or an env instance. ``eval_env``: optional env for evaluation
    (default: a fresh copy). ``run_dir``: where logs and policies go (default:
    ``<out>/<env>_<algo>_s<seed>_<time>``, unique); it must not hold another run unless
    ``overwrite=True``, which deletes that run first. ``**hyperparameters``: any field of
    :class:`dsact.config.RunConfig` or of the algorithm's config class (e.g.
    :class:`dsact.config.DSACConfig`); one the algorithm does not read is a ConfigError.
    """

    def __init__(self, env: str | gym.Env = "Pendulum-v1", *, eval_env: gym.Env | None = None,
                 run_dir: str | Path | None = None, overwrite: bool = False,
                 **hyperparameters: Any):
        env_id = self._take_env(env)
        self._setup(build_config(env_id=env_id, **hyperparameters), eval_env, run_dir, overwrite)

    def _take_env(self, env) -> str:
        if isinstance(env, gym.vector.VectorEnv):
            raise ConfigError(
                "DSACT takes a single env, not a gymnasium vector env; for several envs pass"
                " the env id with num_envs=N (e.g. DSACT('Pendulum-v1', num_envs=4,"
                " samples_per_iteration=20))")
        if isinstance(env, str):
            self._env = None
            return env
        self._env = env
        return env.spec.id if env.spec is not None else type(env.unwrapped).__name__

    def _setup(self, config: Config, eval_env, run_dir, overwrite: bool) -> None:
        self.config = config
        self._eval_env = eval_env
        self._run_dir = Path(run_dir) if run_dir is not None else None
        self._overwrite = bool(overwrite)
        self._trainer: TrainerBase | None = None
        self._algo = None
        #: how the run starts (:mod:`dsact.training.lifecycle`); a loaded file's, until learn()
        self._origin: Origin = NEW
        self._state = None  # the algorithm's state pytree after load()
        self._counters = {"iteration": 0, "env_steps": 0}  # a loaded file's
        self.spec: EnvSpec | None = None
        self._policy: Policy | None = None

    # --- training ---------------------------------------------------------------------------
    @property
    def run_dir(self) -> Path:
        if self._run_dir is None:
            rc = self.config.run
            name = rc.run_name or rundir.default_run_name(rc.env_id, rc.algo, rc.seed, Path(rc.out))
            self._run_dir = Path(rc.out) / name
        return self._run_dir

    def setup(self) -> "DSACT":
        """Validate the env and claim the run directory now (:meth:`learn` does it on its
        first call); a bad env or a directory that holds another run is refused here."""
        self._get_trainer()
        return self

    @property
    def iteration(self) -> int:
        """Iterations trained so far (the paper's unit)."""
        if self._trainer is not None:
            return self._trainer.iteration
        return self._counters["iteration"]

    @property
    def warmup_steps_left(self) -> int:
        """Env steps of uniform-random warm-up (or, after :meth:`load`, of the loaded policy)
        still to come before the first update; 0 for on-policy algorithms."""
        return self._get_trainer().warmup_steps_left()

    @classmethod
    def resume(cls, run_dir: str | Path, iterations: int | None = None) -> "DSACT":
        """The run in ``run_dir``, restored from its newest complete checkpoint (exactly:
        with the replay buffer in the checkpoint, the rest of the run writes what a run that
        never stopped writes). ``iterations``: a new total for the run (not fewer than done).
        :meth:`learn` then continues in the same directory; ``model.config.run.iterations``
        is the run's total."""
        trainer = resume_run(Path(run_dir), iterations)
        model = cls.__new__(cls)
        model._env = None
        model._setup(trainer.config, None, trainer.run_dir, False)
        model._trainer, model._algo, model.spec = trainer, trainer.algo, trainer.spec
        return model

    @property
    def resumed_from(self) -> Path | None:
        """The checkpoint a :meth:`resume` started from."""
        return None if self._trainer is None else self._trainer.resumed_from

    def _get_trainer(self) -> TrainerBase:
        if self._trainer is None:
            self._trainer = start_run(self.config, self.run_dir, self._origin, env=self._env,
                                      eval_env=self._eval_env, overwrite=self._overwrite)
            self._origin = NEW  # a fork's buffer arrays are the trainer's now
            self._algo, self.spec = self._trainer.algo, self._trainer.spec
        return self._trainer

    def learn(self, total_timesteps: int | None = None, callback: Callback | None = None, *,
              iterations: int | None = None, hooks: Sequence[Hook] = ()) -> "DSACT":
        """Train for ``total_timesteps`` more env steps (as SB3 counts them: the warm-up's
        included, rounded up to whole iterations), or for ``iterations`` more iterations (the
        paper's unit: for the paper protocol 20 env steps and one update each).
        ``callback(info)`` is called after each iteration (``info`` has iteration,
        env_steps, and the evaluation row when one ran) and stops training by returning
        ``False``; a list of callbacks is called in order. A ``total_timesteps`` below the
        warm-up still to come is refused (it would collect more than asked for). Calling
        learn() again continues; after :meth:`load`, the counters continue from the saved
        model's, in a new run directory. ``hooks``: side jobs of the loop
        (:class:`dsact.training.Hook`, called with the trainer at each iteration and each
        safe point), after its own."""
        if (total_timesteps is None) == (iterations is None):
            raise ConfigError("learn() takes total_timesteps (env steps, as in SB3) or"
                              " iterations= (the paper's unit), one of them")
        name, n = (("iterations", iterations) if iterations is not None
                   else ("total_timesteps", total_timesteps))
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
            raise ConfigError(f"{name} must be a positive integer; got {n!r}")
        callback = as_callback(callback)
        if iterations is None and self._trainer is None:  # refused before the run exists
            origin = self._origin
            registry.get(self.config.run.algo).trainer_class().check_env_step_budget(
                self.config.run, int(n), isinstance(origin, New) or getattr(origin, "random_warmup", False))
        trainer = self._get_trainer()
        more = int(n) if iterations is not None else trainer.iterations_for_env_steps(int(n))
        trainer.run(trainer.iteration + more, callback, hooks)
        self._state = trainer.state
        return self

    @property
    def num_timesteps(self) -> int:
        """Env steps collected so far (SB3's name)."""
        if self._trainer is not None:
            return self._trainer.env_steps
        return self._counters["env_steps"]

    @property
    def history(self) -> list[dict[str, float]]:
        """The evaluation rows (as in progress.csv) logged so far."""
        return [] if self._trainer is None else list(self._trainer.history)

    def get_env(self) -> gym.Env | gym.vector.VectorEnv | None:
        """The env the model trains on: the instance given to the constructor, else (once
        training has started) the one the trainer made -- one gymnasium env, or its vector
        env when ``num_envs > 1``; None before that, and with ``sampler="ray"`` or
        ``"ray-async"`` (the envs live in the Ray actors)."""
        if self._env is not None:
            return self._env
        return None if self._trainer is None else self._trainer.sampler.env

    def close(self) -> None:
        if self._trainer is not None:
            self._trainer.close()

    # --- acting -----------------------------------------------------------------------------
    @property
    def policy(self) -> Policy:
        """The current policy, for inference on its own (:class:`dsact.policy.jax_policy.Policy`):
        ``policy.predict(obs)``, ``policy(obs)``, ``policy.save(path)``. It follows further
        training: the same object acts with the newest parameters."""
        if self._state is None and self._trainer is None:
            raise RuntimeError("the model has no parameters yet: call learn() or load() first")
        if self._policy is None:
            meta = {"config": self.config.to_dict(), "env": self.spec.to_dict()}
            self._policy = Policy(self._algo, lambda: self._algo.policy_actor(self._current_state()), self.spec,
                                  meta, key=self._current_state().key)
        return self._policy

    def _current_state(self):
        return self._trainer.state if self._trainer is not None else self._state

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """``(action, state)`` for one observation or a batch, as SB3's ``predict``: the
        action(s) in the env's units and ``state`` passed through (the policy is not
        recurrent). Deterministic (the tanh of the mean) unless ``deterministic=False``."""
        return self.policy.predict(obs, state, episode_start, deterministic)

    # --- files ------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the full training state (all networks, optimisers, alpha, b, omega, RNG) and
        the config to one msgpack file, atomically. The replay buffer is not included."""
        if self._trainer is None and self._state is None:
            raise RuntimeError("nothing to save: call learn() first")
        path = _check_file_target(path)
        state = self._current_state()
        if self._trainer is not None:
            counters = {"iteration": self._trainer.iteration, "env_steps": self._trainer.env_steps}
        else:
            counters = dict(self._counters)
        meta = {"kind": "model", "config": self.config.to_dict(), "env": self.spec.to_dict(),
                **counters}
        arrays = serialization.flatten_pytree(jax.device_get(state), "state/")
        serialization.save_arrays(path, arrays, meta)
        return path

    @classmethod
    def load(cls, path: str | Path, env: str | gym.Env | None = None, *,
             eval_env: gym.Env | None = None, run_dir: str | Path | None = None,
             overwrite: bool = False, random_warmup: bool = False, **settings) -> "DSACT":
        """Load a model written by :meth:`save`, or a run's full-state checkpoint
        (``RUN/checkpoints/ckpt_*.msgpack``); ``env`` (an id or an instance with the same
        spaces) defaults to the saved env id. ``settings`` may change any setting the
        algorithm reads (e.g. ``out``, ``run_name``, ``eval_every``, ``risk_lambda``, or with
        ``env`` the task's variant) for further learning; the network shapes must stay those
        of the file.

        :meth:`learn` then continues the saved run's iteration and env-step counters (and its
        policy-delay phase) in a **new** run directory (a fresh default name unless
        ``run_name``/``run_dir`` is given; never the saved run's, whose files stay as they
        are). A model file holds no replay buffer; the uniform-random warm-up is skipped and
        the loaded policy collects the first minibatch, unless ``random_warmup=True``. A
        checkpoint carries on everything it holds -- the replay buffer (its transitions keep
        the rewards of the env that collected them), the random streams, the metrics not yet
        logged -- but the evaluation log and the wall clock, which are the new run's: with
        unchanged settings the new run trains as ``dsact train --resume`` would."""
        return cls._load(path, env, API_WORDS, eval_env=eval_env, run_dir=run_dir,
                         overwrite=overwrite, random_warmup=random_warmup, **settings)

    @classmethod
    def _load(cls, path, env, words: dict[str, str], *, eval_env=None, run_dir=None,
              overwrite: bool = False, random_warmup: bool = False, **settings) -> "DSACT":
        """:meth:`load`, its refusals in ``words`` (the API's, or the command line's)."""
        arrays, meta = serialization.load_arrays(path)
        if meta.get("kind") not in ("model", "checkpoint"):
            raise FileFormatError(f"{path}: not a dsact model file or checkpoint"
                                  f" (kind={meta.get('kind')!r}); {words['not_a_model']}")
        saved = config_from_dict(meta["config"])
        spec = EnvSpec.from_dict(meta["env"])
        if env is not None:
            _check_same_spaces(spec, env, path, words["env"])
        if spec.wrappers and (env is None or isinstance(env, str)
                              or instance_wrappers(env) != tuple(spec.wrappers)):
            given = ("" if env is None else f"; {words['env']} is "
                     + (f"the id {env}" if isinstance(env, str) else
                        f"an env with {', '.join(instance_wrappers(env)) or 'no wrappers'}"))
            raise ConfigError(
                f"{path}: the model was trained on a wrapped env instance ({spec.env_id} with"
                f" {', '.join(spec.wrappers)}), which the env id alone does not rebuild{given};"
                f" {words['wrapped']}")
        model = cls.__new__(cls)
        env_id = model._take_env(env if env is not None else spec.env_id)
        config = with_settings(saved, **{"env_id": env_id, "run_name": None, **settings})
        model._setup(config, eval_env, run_dir, overwrite)
        model.spec = spec
        model._algo = registry.algorithm_for_run(model.config, spec)
        template = jax.eval_shape(model._algo.init, jax.random.PRNGKey(0))
        model._state = serialization.unflatten_like(template, arrays, "state/", str(path))
        updates = int(np.asarray(model._state.step))
        model._counters = {
            "iteration": int(meta.get("iteration", updates // saved.run.updates_per_iteration)),
            "env_steps": int(meta.get("env_steps", 0))}
        if meta["kind"] == "checkpoint":
            if random_warmup:
                raise ConfigError(f"{path} is a checkpoint: its replay buffer and counters carry"
                                  " on, so there is no warm-up to make uniform-random")
            model._origin = Fork(arrays, meta, Path(path))
        else:
            model._origin = FromModel(model._state, **model._counters, source=Path(path),
                                      random_warmup=bool(random_warmup))
        return model


def _check_file_target(path) -> Path:
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"cannot save to {path}: it is a directory; give a file name,"
                          f" e.g. {path / 'model.dsact'}")
    if not path.parent.is_dir():
        raise ConfigError(f"cannot save to {path}: the directory {path.parent} does not exist;"
                          " create it first")
    return path


#: How :meth:`DSACT.load`'s refusals name things to a Python user (the command line has its own).
API_WORDS = {
    "not_a_model": "policies from a run directory are loaded with load_policy()",
    "env": "the env passed to load()",
    "wrapped": "pass env= the same wrapped env (its statistics as they were in training)"}


def _check_same_spaces(spec: EnvSpec, env, path, what: str = API_WORDS["env"]) -> None:
    """The env given to :meth:`DSACT.load` (``what`` names it) must have the saved model's
    spaces."""
    if isinstance(env, str):
        probe = make_env(env)
        spaces = (probe.observation_space, probe.action_space)
        probe.close()
    else:
        spaces = (env.observation_space, env.action_space)
    try:
        other = env_spec(spec.env_id, *spaces)
    except EnvError as exc:
        raise ConfigError(f"{path}: {what} cannot run this model: {exc}") from None
    if (other.obs_shape, other.act_low, other.act_high) != (spec.obs_shape, spec.act_low, spec.act_high):
        raise ConfigError(
            f"{path}: the model was trained on {spec.env_id} (observations {spec.obs_shape},"
            f" actions in [{list(spec.act_low)}, {list(spec.act_high)}]); {what}"
            f" has observations {other.obs_shape} and actions in [{list(other.act_low)},"
            f" {list(other.act_high)}]")


def evaluate_policy(policy, env: str | gym.Env | None = None, n_eval_episodes: int = 10,
                    seed: int = 0, return_episode_rewards: bool = False, on_frame=None):
    """Play ``n_eval_episodes`` deterministic episodes, as Stable-Baselines3's function of
    that name does: ``(mean, std)`` of the returns, or the returns themselves with
    ``return_episode_rewards``. ``policy``: a :class:`DSACT` model, a :class:`Policy`, an
    exported :class:`~dsact.policy.runtime.NumpyPolicy`, or a path to any of those files or a run
    directory. ``env``: an env id or instance (default: the policy's own env, rebuilt from its
    id and the run's env settings; a policy trained on a wrapped env instance must be given
    that env; a :class:`DSACT` model trained on an env instance plays that env). Running
    statistics of the env's wrappers (``NormalizeObservation``, ``NormalizeReward``) are
    frozen while it plays: evaluating never moves a training env's statistics. Episode k starts from the k-th seed of ``SeedSequence([seed, 0])``, the start
    states ``dsact eval --seed`` uses. ``on_frame(t)`` is called after each step of a
    one-episode evaluation (to render it)."""
    from .envs import make_run_env
    from .evaluate import Evaluator
    from .policy.export import load_any, player_env_config, player_info

    if isinstance(policy, (str, Path)):
        policy = load_any(policy)
    elif isinstance(policy, DSACT):
        if env is None and policy._env is not None:  # the env instance it trains on
            env = policy.get_env()
        policy = policy.policy
    if isinstance(n_eval_episodes, bool) or not isinstance(n_eval_episodes, numbers.Integral) \
            or n_eval_episodes < 1:
        raise ConfigError(f"n_eval_episodes must be a positive integer; got {n_eval_episodes!r}")
    info = player_info(policy)
    if env is None:
        rc = player_env_config(info, "this policy")
        fns = [lambda: make_run_env(rc) for _ in range(n_eval_episodes)]
    elif isinstance(env, str):
        fns = [lambda: make_env(env) for _ in range(n_eval_episodes)]
    else:
        fns = [lambda: env]
    evaluator = Evaluator(fns, n_eval_episodes, seed, info["env_id"])
    try:
        with frozen_statistics(None if env is None or isinstance(env, str) else env):
            returns = evaluator.run(policy, on_frame=on_frame)
    finally:
        if env is None or isinstance(env, str):
            evaluator.close()
    if return_episode_rewards:
        return [float(r) for r in returns]
    return float(np.mean(returns)), float(np.std(returns))
