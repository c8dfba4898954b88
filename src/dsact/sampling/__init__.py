"""Where transitions come from and where they are kept: the local vector sampler
(:mod:`.vector`), the synchronous and rate-limited asynchronous Ray samplers and the Ray
evaluator (:mod:`.ray_samplers`, :mod:`.rate_limiter`), and the replay buffer
(:mod:`.replay`)."""


def __getattr__(name: str):
    # ``dsact.sampling`` was the vector sampler's module: its names, for one more version
    import importlib

    if name in ("vector", "replay", "ray_samplers", "rate_limiter") or name.startswith("_"):
        raise AttributeError(f"module 'dsact.sampling' has no attribute {name!r}")
    vector = importlib.import_module("dsact.sampling.vector")
    if hasattr(vector, name):
        from .._moved import warn_moved

        warn_moved(f"dsact.sampling.{name}", f"dsact.sampling.vector.{name}")
        return getattr(vector, name)
    raise AttributeError(f"module 'dsact.sampling' has no attribute {name!r}")
