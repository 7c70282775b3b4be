"""The training recipe as one frozen dataclass; it travels inside every checkpoint and the run's log."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from train.augment import AugmentConfig
from train.errors import TrainError
from train.loss import LossGains


@dataclass(frozen=True)
class TrainConfig:
    """Everything one `coldpick train` run needs; defaults are yolov5's unless a comment says why not."""

    data: str  # a YOLO data.yaml, or "sim"
    variant: str = "all"
    scale: str = "n"
    imgsz: int = 416  # the exported (square) input size; also the long side images are cached at
    train_hw: tuple[int, int] | None = None  # training canvas (h, w); None = (imgsz, imgsz)
    epochs: int = 30
    batch: int = 16
    nbs: int = 64  # nominal batch: gradients accumulate over nbs / batch steps, weight decay scales with it
    out: str = "runs/train"
    device: str = "auto"
    weights: str | None = None  # start from this checkpoint's weights (fine-tuning) instead of from scratch
    seed: int = 0
    workers: int = 0  # loader processes; 0 keeps augmentation in the main process (best on 2 shared cores)
    cache: bool = True  # keep resized images in RAM
    # Optimiser. ultralytics picks AdamW at lr 0.002 for runs under 10k iterations, SGD 0.01 above.
    optimizer: str = "sgd"
    lr0: float = 0.01
    lrf: float = 0.01  # final lr = lr0 * lrf, reached by a cosine
    momentum: float = 0.937  # SGD momentum / Adam beta1
    weight_decay: float = 5e-4
    warmup_epochs: float = 3.0
    warmup_min_iters: int = 100
    warmup_momentum: float = 0.8
    warmup_bias_lr: float = 0.1
    grad_clip: float = 10.0  # max gradient norm
    ema_decay: float = 0.9999
    # EMA decay ramps as ema_decay * (1 - exp(-updates / ema_tau)): a SMALL tau reaches 0.9999 at once and the
    # EMA then averages over ~10k steps, far longer than a short CPU run (it lags the model); keep tau near
    # the run's optimiser-step count or above.
    ema_tau: float = 2000.0
    close_mosaic: int = 0  # turn mosaic off for the last N epochs, so the end matches letterboxed inputs
    val_every: int = 1
    conf_thres: float = 0.25  # operating point for precision/recall/FN/FP in the log
    # Synthetic data (DATA=sim): image counts and seeds; val uses its own seed so training never sees it.
    sim_train: int = 2000
    sim_val: int = 200
    sim_seed: int = 0
    sim_val_seed: int = 1000
    cache_dir: str = "cache"  # rendered synthetic datasets, keyed by counts and seeds (gitignored)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    gains: LossGains = field(default_factory=LossGains)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise TrainError(f"training config has unknown keys {sorted(unknown)}")
        d["augment"] = AugmentConfig(**d.get("augment", {}))
        d["gains"] = LossGains(**d.get("gains", {}))
        if d.get("train_hw") is not None:
            d["train_hw"] = tuple(d["train_hw"])
        return cls(**d)

    @property
    def canvas_hw(self) -> tuple[int, int]:
        return tuple(self.train_hw) if self.train_hw else (self.imgsz, self.imgsz)

    def check(self) -> None:
        """Range checks with messages that name the option."""
        if self.imgsz % 32 or self.imgsz < 64:
            raise TrainError(f"--imgsz {self.imgsz}: must be a multiple of 32 and >= 64")
        h, w = self.canvas_hw
        if h % 32 or w % 32 or min(h, w) < 64:
            raise TrainError(f"--train-hw {h} {w}: both must be multiples of 32 and >= 64")
        for name in ("epochs", "batch", "nbs", "val_every"):
            if getattr(self, name) < 1:
                raise TrainError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.optimizer not in ("sgd", "adamw"):
            raise TrainError(f"--optimizer {self.optimizer!r}: expected sgd or adamw")
        if not 0 < self.lr0 < 1:
            raise TrainError(f"--lr0 {self.lr0}: expected 0 < lr0 < 1")
        if self.workers < 0:
            raise TrainError(f"--workers {self.workers}: must be >= 0")
        if self.sim_train < 1 or self.sim_val < 1:
            raise TrainError("--sim-train and --sim-val must be >= 1")
