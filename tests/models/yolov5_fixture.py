"""Write a checkpoint exactly as the ultralytics/yolov5 repository pickles one, without its code installed.

A throwaway `models` package with yolov5's module paths (models.yolo.DetectionModel, models.common.Conv, ...)
is put first on a subprocess's sys.path; the subprocess re-homes a coldpick model tree onto those classes and
torch.saves it in yolov5's checkpoint layout (half-precision model object, opt dict, numpy best_fitness).
"""

from __future__ import annotations

import copy
import subprocess
import sys
import textwrap
from pathlib import Path

import torch

FAKE_COMMON = ["Conv", "DWConv", "Bottleneck", "C3", "SPPF", "Concat", "GhostConv", "GhostBottleneck", "C3Ghost"]

CHILD = textwrap.dedent("""
    import pickle, sys
    import numpy as np, torch
    import models.common as common, models.yolo as yolo

    class Rehome(pickle.Unpickler):
        def find_class(self, module, name):
            if module == "models.blocks":
                return getattr(common, name)
            if module == "models.yolo":
                return getattr(yolo, name)
            return super().find_class(module, name)

    src, dst = sys.argv[1], sys.argv[2]
    mod = type(sys)("rehome"); mod.Unpickler = Rehome; mod.load = lambda f, **kw: Rehome(f, **kw).load()
    model = torch.load(src, pickle_module=mod, weights_only=False)
    assert type(model).__module__ == "models.yolo", type(model)
    ckpt = {"epoch": -1, "best_fitness": np.float64(0.61), "model": model.half(), "ema": None, "updates": None,
            "optimizer": None, "opt": {"imgsz": 416, "data": "data/cartons.yaml", "epochs": 3},
            "git": {"url": "https://github.com/ultralytics/yolov5"}, "date": "2023-05-01T00:00:00"}
    torch.save(ckpt, dst)
""")


def write_yolov5_checkpoint(model, tmp_path: Path, name: str = "yolov5.pt") -> Path:
    """Save `model` (a coldpick DetectionModel) as a yolov5-repository checkpoint; returns its path."""
    fake = tmp_path / "fake_yolov5"
    (fake / "models").mkdir(parents=True, exist_ok=True)
    (fake / "models" / "__init__.py").write_text("")
    (fake / "models" / "common.py").write_text(
        "from torch import nn\n" + "".join(f"class {c}(nn.Module):\n    pass\n" for c in FAKE_COMMON))
    (fake / "models" / "yolo.py").write_text(
        "from torch import nn\nclass DetectionModel(nn.Module):\n    pass\nclass Detect(nn.Module):\n    pass\n")
    tree = copy.deepcopy(model).float()
    del tree.spec  # a coldpick dataclass; yolov5 models carry only the yaml dict
    for row in tree.yaml["head"]:
        if row[2] == "nn.Upsample":
            row[3][0] = "None"  # yolov5 reads its YAML with safe_load, which leaves None as the string 'None'
    src = tmp_path / "coldpick_tree.pt"
    torch.save(tree, src)
    dst = tmp_path / name
    proc = subprocess.run([sys.executable, "-c", CHILD, str(src), str(dst)], cwd=fake, capture_output=True,
                          text=True, env={"PYTHONPATH": str(fake), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    return dst
