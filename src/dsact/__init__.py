"""dsact: DSAC-T (Distributional Soft Actor-Critic with Three Refinements) in JAX.

The names below are imported on first use, so that reading a config or running
``dsact --help`` does not import JAX; dsact's env ids are registered with gymnasium on import.
"""

from __future__ import annotations

import importlib

__version__ = "1.0.0"

_EXPORTS = {
    "DSACT": "dsact.api", "evaluate_policy": "dsact.api", "Policy": "dsact.policy.jax_policy",
    "load_policy": "dsact.policy.jax_policy",
    **dict.fromkeys(("Config", "ConfigError", "RunConfig", "AlgoConfig", "DSACConfig",
                     "SACConfig", "TD3Config", "PPOConfig", "TRPOConfig", "build_config"),
                    "dsact.config"),
}
__all__ = list(_EXPORTS)

from . import _moved  # noqa: E402  (the module paths of earlier releases, as aliases)

_moved.install()


def _register_envs() -> None:
    """dsact's env ids (``dsact/MobileRobot-v0``, ...) in gymnasium's registry on ``import
    dsact``, as a gymnasium plugin registers its own; skipped where gymnasium is not
    installed (the numpy runtime alone, on a robot)."""
    try:
        import gymnasium  # noqa: F401
    except ImportError:
        return
    from .envs.tasks import register_tasks

    register_tasks()


_register_envs()


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'dsact' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
