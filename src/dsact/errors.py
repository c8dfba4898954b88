"""The errors dsact raises: for input it cannot use, and for a training run that must stop.
Every layer imports them; this module imports nothing of dsact."""


class ConfigError(ValueError):
    """A configuration value, file or argument that cannot be used; the message says what to
    do instead. The command line prints it as one line and exits with code 2."""


class FileFormatError(ValueError):
    """A file that is not a valid dsact file (truncated, corrupted, tampered or foreign)."""


class TrainingDivergedError(RuntimeError):
    """Non-finite losses or parameters: training stopped, files already written are kept
    (a new run that had written nothing worth keeping is removed, and the message says so).
    ``cause``: what diverged and when, without what became of the files."""

    def __init__(self, message: str, cause: str = ""):
        super().__init__(message)
        self.cause = cause or message


class CheckpointWriteError(RuntimeError):
    """A checkpoint could not be written (disk full, permissions); the previous one is intact."""


class TrainingInterrupted(Exception):
    """SIGINT/SIGTERM arrived: a checkpoint was written and training stopped."""

    def __init__(self, signal_name: str, checkpoint):
        super().__init__(f"{signal_name}: checkpoint written to {checkpoint}")
        self.signal_name, self.checkpoint = signal_name, checkpoint
