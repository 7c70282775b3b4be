"""Errors of the training side: bad datasets and bad training requests, worded for the user."""

from edge_runtime.errors import ColdpickError


class DataError(ColdpickError):
    """A dataset problem: a missing folder, a malformed data.yaml, a label out of range, no images."""


class TrainError(ColdpickError):
    """A training or evaluation request that cannot run: unknown device, bad resume file, wrong model."""
