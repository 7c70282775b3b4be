"""Read a checkpoint written by the ultralytics/yolov5 repository without its code, by restricted unpickling.

A yolov5 `.pt` is a pickled dict whose `model` (and `ema`) entry is a whole pickled `nn.Module` tree of
yolov5 classes. Unpickling it normally would import and run yolov5's code (or anything else the pickle names).
Here every global the pickle asks for must be in CLASS_MAPPING, and yolov5's own classes are mapped onto inert
stand-ins: plain `nn.Module`s that only hold the restored attributes, so we can read `yaml`, `names` and the
state dict. The weights are then loaded into coldpick's own model (models.yolo). Anything else is refused.

The mapping (documented in docs/model_variants.md as well):

| pickle global                                   | becomes                                  |
|-------------------------------------------------|------------------------------------------|
| models.yolo.DetectionModel, models.yolo.Model   | stand-in `Yolov5Module` subclass         |
| models.yolo.Detect                              | stand-in                                 |
| models.common.{Conv, DWConv, Bottleneck, C3, SPPF, SPP, Focus, Concat, GhostConv, GhostBottleneck, C3Ghost} | stand-ins |
| torch.nn.modules.{Sequential, ModuleList, Conv2d, BatchNorm2d, SiLU, Identity, MaxPool2d, Upsample} | the torch classes (never run) |
| torch._utils._rebuild_tensor_v2, _rebuild_parameter; torch *Storage types | torch's tensor rebuilders |
| collections.OrderedDict; set, frozenset; _codecs.encode; numpy scalar/dtype/ndarray reconstructors; pathlib paths | themselves (plain data) |
"""

from __future__ import annotations

import codecs
import collections
import pathlib
import pickle
import types

import numpy as np
import torch
from torch import nn

from models.errors import CheckpointError


class Yolov5Module(nn.Module):
    """Inert stand-in for a yolov5 class: keeps the unpickled attributes, has no forward."""

    yolov5_class = ""

    def forward(self, *args):
        raise CheckpointError(f"stand-in for yolov5's {self.yolov5_class} cannot run; load it with models.checkpoint")


def _stand_in(module: str, name: str) -> type[Yolov5Module]:
    return type(name, (Yolov5Module,), {"yolov5_class": f"{module}.{name}", "__module__": __name__})


_YOLOV5_CLASSES = {
    "models.yolo": ("DetectionModel", "Model", "Detect"),
    "models.common": (
        "Conv", "DWConv", "Bottleneck", "C3", "SPPF", "SPP", "Focus", "Concat", "GhostConv", "GhostBottleneck",
        "C3Ghost",
    ),
}

_TORCH_MODULES = (
    nn.Sequential, nn.ModuleList, nn.Conv2d, nn.BatchNorm2d, nn.SiLU, nn.Identity, nn.MaxPool2d, nn.Upsample,
)


def _numpy_globals() -> dict[tuple[str, str], object]:
    # numpy 2 moved numpy.core to numpy._core; pickles from either era name one or the other.
    multiarray = np._core.multiarray
    out = {}
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        out[(mod, "scalar")] = multiarray.scalar
        out[(mod, "_reconstruct")] = multiarray._reconstruct
    out[("numpy", "dtype")] = np.dtype
    out[("numpy", "ndarray")] = np.ndarray
    for dt in ("Float64DType", "Float32DType", "Int64DType", "Int32DType", "BoolDType"):
        if hasattr(np.dtypes, dt):
            out[("numpy.dtypes", dt)] = getattr(np.dtypes, dt)
    return out


CLASS_MAPPING: dict[tuple[str, str], object] = {
    **{(mod, name): _stand_in(mod, name) for mod, names in _YOLOV5_CLASSES.items() for name in names},
    **{(cls.__module__, cls.__name__): cls for cls in _TORCH_MODULES},
    ("torch._utils", "_rebuild_tensor_v2"): torch._utils._rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): torch._utils._rebuild_parameter,
    ("torch", "Size"): torch.Size,
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("_codecs", "encode"): codecs.encode,
    **{(mod, cls.__name__): cls for mod in ("builtins", "__builtin__") for cls in (set, frozenset)},  # Module sets  # protocol 2 spells bytes (numpy scalars) as encode(str, "latin1")
    ("pathlib", "PosixPath"): pathlib.PosixPath,
    ("pathlib", "Path"): pathlib.Path,
    **_numpy_globals(),
}


class RestrictedUnpickler(pickle.Unpickler):
    """An Unpickler that resolves only the globals in CLASS_MAPPING and refuses everything else."""

    def find_class(self, module: str, name: str):
        try:
            return CLASS_MAPPING[(module, name)]
        except KeyError:
            raise CheckpointError(
                f"refusing to unpickle {module}.{name}: it is not in coldpick's yolov5 class mapping "
                f"(see models/yolov5_pickle.py); only yolov5 detection checkpoints can be loaded"
            ) from None


# torch.load(pickle_module=...) needs a module-like object with Unpickler and load.
restricted_pickle = types.SimpleNamespace(
    __name__="coldpick_restricted_pickle",
    Unpickler=RestrictedUnpickler,
    load=lambda f, **kw: RestrictedUnpickler(f, **kw).load(),
)


def load_yolov5_pickle(path) -> dict:
    """torch.load a yolov5 checkpoint through the restricted unpickler; returns the checkpoint dict."""
    ckpt = torch.load(path, map_location="cpu", pickle_module=restricted_pickle, weights_only=False)
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get("model"), nn.Module):
        raise CheckpointError(f"{path}: not a yolov5 checkpoint (expected a dict with a pickled 'model')")
    return ckpt


def yolov5_model_object(ckpt: dict) -> Yolov5Module:
    """The model yolov5 itself would load: the EMA weights when present, else `model`."""
    model = ckpt["ema"] if ckpt.get("ema") is not None else ckpt["model"]
    if not isinstance(model, Yolov5Module) or model.yolov5_class not in (
        "models.yolo.DetectionModel", "models.yolo.Model",
    ):
        got = getattr(model, "yolov5_class", type(model).__name__)
        raise CheckpointError(f"yolov5 checkpoint holds a {got}, not a yolov5 DetectionModel")
    return model
