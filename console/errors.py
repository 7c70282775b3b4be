"""The console's user-facing errors."""

from edge_runtime.errors import ColdpickError, ConfigError


class ConsoleError(ColdpickError):
    """A console problem worded for the operator or the installer."""


class ConsoleConfigError(ConfigError):
    """A bad `[console]` setting or credentials file; the message names the key or the file and line."""


class CommandRefused(ConsoleError):
    """The loop refused an operator command (wrong mode, outside the envelope, e-stop latched...)."""
