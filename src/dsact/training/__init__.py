"""Training runs: :func:`make_trainer` builds the trainer the registry names for an algorithm,
the off-policy loop (:class:`Trainer`) or the on-policy one (:class:`OnPolicyTrainer`), on
the shared parts of :mod:`dsact.training.base`."""

from ..errors import CheckpointWriteError, TrainingDivergedError, TrainingInterrupted
from .base import TrainerBase, make_trainer
from .offpolicy import Trainer
from .onpolicy import OnPolicyTrainer
from .session import Callback, PlainProgress, as_callback

__all__ = ["make_trainer", "TrainerBase", "Trainer", "OnPolicyTrainer", "Callback",
           "as_callback", "PlainProgress", "TrainingDivergedError", "CheckpointWriteError",
           "TrainingInterrupted"]
