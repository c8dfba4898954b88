"""Where transitions come from and where they are kept: the local vector sampler
(:mod:`.vector`), the synchronous and rate-limited asynchronous Ray samplers and the Ray
evaluator (:mod:`.ray_samplers`, :mod:`.rate_limiter`), and the replay buffer
(:mod:`.replay`)."""
