"""The module paths of earlier releases, kept as aliases for one version: ``import
dsact.runtime`` (the robot scripts' deployment import) gets :mod:`dsact.policy.runtime`, with a
:class:`DeprecationWarning` naming the new path. Installed by ``import dsact``; the aliases go
in version 1.2 (CHANGELOG.md)."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

#: old module -> where it lives now
MOVED = {
    "dsact.checkpoint": "dsact.runs.checkpoint", "dsact.logger": "dsact.runs.logger",
    "dsact.migrate": "dsact.runs.migrate", "dsact.outputs": "dsact.runs.outputs",
    "dsact.rundir": "dsact.runs.rundir", "dsact.serialization": "dsact.runs.serialization",
    "dsact.export": "dsact.policy.export", "dsact.runtime": "dsact.policy.runtime",
    "dsact.rate_limiter": "dsact.sampling.rate_limiter",
    "dsact.ray_sampling": "dsact.sampling.ray_samplers", "dsact.replay": "dsact.sampling.replay",
    "dsact.train_onpolicy": "dsact.training.onpolicy",
}


def warn_moved(old: str, new: str, stacklevel: int = 3) -> None:
    warnings.warn(f"{old} is now {new}; the old name is an alias until dsact 1.2",
                  DeprecationWarning, stacklevel=stacklevel)


class _Aliases(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds the old names and loads them as the new modules themselves (one module object,
    so ``isinstance`` and module state are shared)."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname in MOVED:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        warn_moved(spec.name, MOVED[spec.name], stacklevel=6)
        return importlib.import_module(MOVED[spec.name])

    def exec_module(self, module) -> None:
        pass  # already executed under its new name


def install() -> None:
    if not any(isinstance(f, _Aliases) for f in sys.meta_path):
        sys.meta_path.append(_Aliases())
