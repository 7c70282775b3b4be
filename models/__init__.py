"""The improved-YOLOv5 model family (torch side) and the shipped weights.

This package's __init__ imports no torch: the edge runtime finds the shipped ONNX models through
`weights_dir()`. The torch code lives in submodules: models.blocks, models.variants (torch-free data),
models.yolo (build_model), models.checkpoint, models.profile, models.yolov5_pickle.
"""

from importlib.resources import files
from importlib.resources.abc import Traversable

DEFAULT_MODEL_NAME = "coldpick-all-n-384x640.onnx"


def weights_dir() -> Traversable:
    """The folder of shipped weights inside the installed package (models/weights/)."""
    return files("models") / "weights"
