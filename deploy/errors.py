"""The deploy package's user errors."""

from edge_runtime.errors import ColdpickError


class DeployError(ColdpickError):
    """Installing or uninstalling the edge-box layout failed; the message names the path or command."""
