"""Export errors: the CLI prints them as one line and exits 2; no output file is left behind."""

from edge_runtime.errors import ColdpickError


class ExportError(ColdpickError):
    """An export cannot be done as asked (bad options, checker failure, unreadable calibration images)."""


class ParityError(ExportError):
    """ONNX Runtime disagrees with PyTorch beyond the stated tolerance."""


class Int8AgreementError(ExportError):
    """The INT8 model strays from the FP32 model beyond the stated bound."""
