"""Optimiser, learning-rate schedule (linear warm-up, then cosine) and the weight EMA, as in yolov5."""

from __future__ import annotations

import math
from copy import deepcopy

import numpy as np
import torch
from torch import nn

from train.config import TrainConfig


def build_optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    """Three parameter groups as in yolov5: 0 biases (no decay), 1 weights (decay), 2 norm weights (no decay)."""
    norms = tuple(v for k, v in nn.__dict__.items() if "Norm" in k and isinstance(v, type))
    biases, weights, norm_weights = [], [], []
    for module in model.modules():
        for name, p in module.named_parameters(recurse=False):
            if name == "bias":
                biases.append(p)
            elif isinstance(module, norms):
                norm_weights.append(p)
            else:
                weights.append(p)
    accumulate = max(round(cfg.nbs / cfg.batch), 1)
    decay = cfg.weight_decay * cfg.batch * accumulate / cfg.nbs
    if cfg.optimizer == "adamw":
        opt = torch.optim.AdamW(biases, lr=cfg.lr0, betas=(cfg.momentum, 0.999), weight_decay=0.0)
    else:
        opt = torch.optim.SGD(biases, lr=cfg.lr0, momentum=cfg.momentum, nesterov=True)
    opt.add_param_group({"params": weights, "weight_decay": decay})
    opt.add_param_group({"params": norm_weights, "weight_decay": 0.0})
    for g in opt.param_groups:
        g["initial_lr"] = cfg.lr0
    return opt


class LRSchedule:
    """lr and momentum per iteration: linear warm-up over the first iterations, then cosine from lr0 to lr0*lrf."""

    def __init__(self, cfg: TrainConfig, iters_per_epoch: int):
        self.cfg = cfg
        self.total = cfg.epochs * iters_per_epoch
        self.warmup = min(max(round(cfg.warmup_epochs * iters_per_epoch), cfg.warmup_min_iters), self.total // 2)

    def factor(self, it: int) -> float:
        """The cosine multiplier of lr0 at iteration it (1 at the start, lrf at the end)."""
        x = min(it / max(self.total, 1), 1.0)
        return ((1 - math.cos(x * math.pi)) / 2) * (self.cfg.lrf - 1) + 1

    def apply(self, opt: torch.optim.Optimizer, it: int) -> float:
        """Set each group's lr (and SGD momentum / Adam beta1) for iteration it; returns the weights' lr."""
        target = self.cfg.lr0 * self.factor(it)
        for j, g in enumerate(opt.param_groups):
            if it < self.warmup:
                start = self.cfg.warmup_bias_lr if j == 0 else 0.0  # biases start high in yolov5's warm-up
                g["lr"] = float(np.interp(it, [0, self.warmup], [start, target]))
                mom = float(np.interp(it, [0, self.warmup], [self.cfg.warmup_momentum, self.cfg.momentum]))
            else:
                g["lr"] = target
                mom = self.cfg.momentum
            if "momentum" in g:
                g["momentum"] = mom
            elif "betas" in g:
                g["betas"] = (mom, g["betas"][1])
        return opt.param_groups[1]["lr"]


class ModelEMA:
    """Exponential moving average of the weights; decay ramps up as d * (1 - exp(-updates / tau))."""

    def __init__(self, model: nn.Module, decay: float = 0.9999, tau: float = 2000.0, updates: int = 0):
        self.ema = deepcopy(model).eval()
        self.decay, self.tau, self.updates = decay, tau, updates
        for p in self.ema.parameters():
            p.requires_grad_(False)
        self._pairs: tuple[int, list[torch.Tensor], list[torch.Tensor]] | None = None

    def _tensors(self, model: nn.Module):
        # state_dict() tensors share storage with the live parameters and buffers, so the lists stay valid;
        # building them once (not per step) and updating with _foreach ops is ~20x faster on a CPU.
        if self._pairs is None or self._pairs[0] != id(model):
            msd, esd = model.state_dict(), self.ema.state_dict()
            keys = [k for k, v in esd.items() if v.dtype.is_floating_point]
            self._pairs = (id(model), [esd[k] for k in keys], [msd[k] for k in keys])
        return self._pairs[1], self._pairs[2]

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.tau))
        ema_t, model_t = self._tensors(model)
        torch._foreach_lerp_(ema_t, model_t, 1 - d)  # ema = d * ema + (1 - d) * model
