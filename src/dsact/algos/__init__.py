"""Algorithms. What a trainer calls on one is exactly :mod:`dsact.algos.protocol`; which class
implements an algo name is in :mod:`dsact.registry` (``registry.make_algorithm``)."""

from .base import Batch, OffPolicyAlgorithm
from .dsac import DSAC, TrainState
from .onpolicy import PPO, TRPO
from .protocol import OffPolicyLearner, OnPolicyLearner
from .sac import SAC
from .td3 import TD3

__all__ = ["DSAC", "SAC", "TD3", "PPO", "TRPO", "Batch", "OffPolicyAlgorithm", "TrainState",
           "OffPolicyLearner", "OnPolicyLearner"]
