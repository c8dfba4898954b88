"""dsact: DSAC-T (Distributional Soft Actor-Critic with Three Refinements) in JAX."""

from .api import DSACT, load_policy
from .config import AlgoConfig, Config, ConfigError, RunConfig, build_config

__all__ = ["DSACT", "load_policy", "AlgoConfig", "RunConfig", "Config", "ConfigError",
           "build_config"]
__version__ = "0.1.0"
