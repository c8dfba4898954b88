"""A trained policy, from the training run to the robot: the JAX policy that runs save and
commands play (:mod:`.jax_policy`, :class:`Policy`), the numpy-only runtime and its one
forward pass (:mod:`.runtime`), export to the runtime's npz or ONNX and the one entry that
opens any policy file (:mod:`.export`, :func:`~.export.load_any`), and latency measurement
(:mod:`.deploy`).

The names below are imported on first use, so that ``dsact.policy.runtime`` runs on a
machine without JAX.
"""

from __future__ import annotations

import importlib

_EXPORTS = {"Policy": "dsact.policy.jax_policy", "load_policy": "dsact.policy.jax_policy",
            "NumpyPolicy": "dsact.policy.runtime", "load_any": "dsact.policy.export"}
__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'dsact.policy' has no attribute {name!r}")
