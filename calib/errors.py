"""The calibration package's user-facing errors."""

from edge_runtime.errors import ColdpickError


class CalibrationError(ColdpickError):
    """A calibration file, board image set or camera description that cannot be used, and why."""
