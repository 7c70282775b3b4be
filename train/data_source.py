"""DATA as the user gives it: a data.yaml path, or `sim` (rendered once into the cache, then read like any YOLO set)."""

from __future__ import annotations

from train.config import TrainConfig
from train.dataset import DataSpec, load_data_yaml


def resolve_data(cfg: TrainConfig) -> DataSpec:
    """The DataSpec a config names; `sim` renders (or reuses) its cached synthetic dataset first."""
    if cfg.data == "sim":
        from train.sim_data import sim_dataset

        return load_data_yaml(sim_dataset(cfg.cache_dir, cfg.sim_train, cfg.sim_val, cfg.sim_seed, cfg.sim_val_seed))
    return load_data_yaml(cfg.data)
