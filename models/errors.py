"""Errors about model weights and checkpoints, worded for the user (the CLI prints them on one line)."""

from edge_runtime.errors import ColdpickError


class ModelError(ColdpickError):
    """A model cannot be built or loaded as asked."""


class CheckpointError(ModelError):
    """A weights file is missing, truncated, of the wrong format, or does not match what was asked for."""
