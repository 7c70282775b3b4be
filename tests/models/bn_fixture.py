"""Give every BatchNorm non-trivial statistics, so a wrong load, fuse or export changes the outputs."""

import torch
from torch import nn


def randomize_batchnorm(module: nn.Module, seed: int = 0) -> nn.Module:
    """Seeded running mean/var and affine parameters in every BatchNorm2d; returns the module in eval mode."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.3, 0.3, generator=g)
                m.running_var.uniform_(0.5, 2.0, generator=g)
                m.weight.uniform_(0.5, 1.5, generator=g)
                m.bias.uniform_(-0.3, 0.3, generator=g)
    return module.eval()
