"""Training runs: :func:`start_run` and :func:`resume_run` start one, in each of its ways
(:mod:`dsact.training.lifecycle`), as the trainer the registry names for its algorithm
(:func:`make_trainer`): the off-policy loop (:class:`Trainer`) or the on-policy one
(:class:`OnPolicyTrainer`), on the shared parts of :mod:`dsact.training.base`; a
:class:`Hook` is a side job a user adds to the loop."""

from ..errors import CheckpointWriteError, TrainingDivergedError, TrainingInterrupted
from .base import TrainerBase, make_trainer
from .hooks import Hook
from .lifecycle import Fork, FromModel, New, resume_run, start_run
from .offpolicy import Trainer
from .onpolicy import OnPolicyTrainer
from .session import Callback, PlainProgress, as_callback

__all__ = ["start_run", "resume_run", "New", "FromModel", "Fork", "Hook", "make_trainer",
           "TrainerBase", "Trainer", "OnPolicyTrainer", "Callback", "as_callback", "PlainProgress", "TrainingDivergedError", "CheckpointWriteError",
           "TrainingInterrupted"]
