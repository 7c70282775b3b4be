"""Where the shipped ONNX models live, and the error for a model file that cannot be used."""

from __future__ import annotations

from pathlib import Path

from edge_runtime.errors import ColdpickError
from models import DEFAULT_MODEL_NAME, weights_dir


class ModelFileError(ColdpickError):
    """An ONNX model is missing, unreadable, or its metadata contradicts its graph."""


def shipped_model_path(name: str = DEFAULT_MODEL_NAME) -> Path:
    """Path of a model inside models/weights/ (it may not exist)."""
    return Path(str(weights_dir() / name))


def default_model_path() -> Path:
    """The shipped default model (models/weights/coldpick-all-n-384x640.onnx), or a ModelFileError saying how to get one."""
    path = shipped_model_path()
    if not path.is_file():
        raise ModelFileError(
            f"no shipped model at {path}; train one (coldpick train), or export weights with "
            f"`coldpick export --weights W.pt --out {path}`, or pass a model with --model / [model] path"
        )
    return path
