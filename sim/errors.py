"""The sim package's user-facing errors."""

from edge_runtime.errors import ColdpickError


class SimError(ColdpickError):
    """A bad request to the synthetic warehouse: an impossible rig, scene or dataset setting."""
