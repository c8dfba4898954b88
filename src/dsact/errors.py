"""The errors dsact raises for input it cannot use (imported by every layer, importing none)."""


class ConfigError(ValueError):
    """A configuration value, file or argument that cannot be used; the message says what to
    do instead. The command line prints it as one line and exits with code 2."""
