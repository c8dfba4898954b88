"""dsact: DSAC-T (Distributional Soft Actor-Critic with Three Refinements) in JAX.

The names below are imported on first use, so that reading a config or running
``dsact --help`` does not import JAX.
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


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'dsact' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
