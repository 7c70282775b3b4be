"""The one place that turns `--device auto|cpu|cuda[:N]` into a torch.device."""

from __future__ import annotations

import torch

from train.errors import TrainError


def select_device(spec: str = "auto") -> torch.device:
    """auto picks CUDA when torch sees a GPU, else the CPU; asking for CUDA without one is an error."""
    spec = spec.strip().lower()
    if spec == "auto":
        return torch.device("cuda:0" if torch.cuda.is_available() else "cpu")
    if spec == "cpu":
        return torch.device("cpu")
    if spec == "cuda" or spec.startswith("cuda:"):
        if not torch.cuda.is_available():
            raise TrainError(f"--device {spec}: torch {torch.__version__} sees no CUDA GPU here "
                             "(use --device cpu or auto)")
        index = int(spec.split(":")[1]) if ":" in spec else 0
        if index >= torch.cuda.device_count():
            raise TrainError(f"--device {spec}: only {torch.cuda.device_count()} CUDA device(s) present")
        return torch.device(f"cuda:{index}")
    raise TrainError(f"--device {spec!r}: expected auto, cpu, cuda or cuda:N")
