"""Train a carton detector (yolov5's recipe on the CPU or a GPU) on the synthetic warehouse or any YOLO dataset.

DATA is a YOLO-format data.yaml (`path`, `train`, `val`, `nc`, `names`; labels beside images/ in labels/), or
`sim`: synthetic cold-store scenes rendered once into cache/ (keyed by counts and seeds), the validation split
from its own seed so training never sees it. The variant decides the box loss: GIoU, or Alpha-DIoU (α = 3)
for `alphadiou` and `all`. Mosaic, HSV and flip augmentation, EMA weights, linear warm-up then a cosine
learning rate, gradient clipping at norm 10 and a fixed seed are always on.

Writes into --out: weights/best.pt and weights/last.pt (each carries its config; last.pt also the training
state for --resume), results.csv (one row per epoch), curves.png (losses and mAP), config.json, summary.json.

examples:
  coldpick train --data sim --epochs 30 --out runs/sim-all-n                the synthetic warehouse
  coldpick train --data scd/data.yaml --variant base --scale s --device auto --batch 32 --out runs/scd
  coldpick train --resume runs/sim-all-n/weights/last.pt                    continue an interrupted run
  coldpick train --data sim --epochs 30 --stop-after 10 --out runs/x        a third now, --resume for the rest
  coldpick train --data scd/data.yaml --weights models/weights/coldpick-all-n-384x640.pt --epochs 20 --out runs/ft
                                                                            fine-tune the shipped model
  coldpick train --data sim --optimizer adamw --lr0 0.0015 --train-hw 256 416 --sim-train 3000 --epochs 12
"""

from __future__ import annotations

import argparse
import json

from edge_runtime.argtypes import SEED_MAX, float_in, int_in
from edge_runtime.errors import require
from models.variants import SCALES, VARIANTS


def add_sim_arguments(parser: argparse.ArgumentParser) -> None:
    """The options that shape DATA=sim (shared with `coldpick eval`)."""
    g = parser.add_argument_group("synthetic data (DATA=sim)")
    g.add_argument("--sim-train", type=int_in(1), default=2000, metavar="N", help="training images (default 2000)")
    g.add_argument("--sim-val", type=int_in(1), default=200, metavar="N", help="validation images (default 200)")
    g.add_argument("--sim-seed", type=int_in(0, SEED_MAX), default=0, metavar="S", help="scene seed of the training set")
    g.add_argument("--sim-val-seed", type=int_in(0, SEED_MAX), default=1000, metavar="S",
                   help="scene seed of the held-out validation set (default 1000)")
    g.add_argument("--cache-dir", default="cache", metavar="DIR", help="where rendered datasets are kept (cache/)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `coldpick train`."""
    parser.add_argument("--data", help="a YOLO data.yaml, or `sim`")
    parser.add_argument("--variant", choices=VARIANTS, default="all", help="model variant (default all)")
    parser.add_argument("--scale", choices=SCALES, default="n", help="model scale (default n)")
    parser.add_argument("--imgsz", type=int, default=416, help="input size the model is validated and exported at")
    parser.add_argument("--train-hw", type=int, nargs=2, metavar=("H", "W"),
                        help="training canvas height and width (default imgsz x imgsz); 256 416 suits 16:9 frames")
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--nbs", type=int, default=64, help="nominal batch for gradient accumulation (default 64)")
    parser.add_argument("--out", default="runs/train", help="run folder (default runs/train)")
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N (default auto)")
    parser.add_argument("--seed", type=int_in(0, SEED_MAX), default=0)
    parser.add_argument("--workers", type=int, default=0, help="data loader processes (default 0: in-process)")
    parser.add_argument("--optimizer", choices=("sgd", "adamw"), default="sgd")
    parser.add_argument("--lr0", type=float, help="initial learning rate (default 0.01 for sgd, 0.002 for adamw)")
    parser.add_argument("--warmup-epochs", type=float, default=3.0)
    parser.add_argument("--ema-tau", type=float, default=2000.0, help="EMA warm-up in optimiser steps (default 2000; a small tau makes the EMA lag a short run)")
    parser.add_argument("--close-mosaic", type=int, default=0, metavar="N", help="no mosaic in the last N epochs")
    parser.add_argument("--mosaic", type=float_in(0.0, 1.0), default=1.0, metavar="P", help="mosaic probability (default 1)")
    parser.add_argument("--val-every", type=int, default=1, metavar="N", help="validate every N epochs")
    parser.add_argument("--no-cache", action="store_true", help="read images from disk each time, not from RAM")
    parser.add_argument("--weights", metavar="PT", help="start from these weights (fine-tune) instead of from scratch")
    parser.add_argument("--resume", metavar="LAST_PT", help="continue the run a last.pt belongs to")
    parser.add_argument("--stop-after", type=int, metavar="N",
                        help="train only N epochs now, then stop; --resume continues on the same schedule")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (logs only)")
    add_sim_arguments(parser)


def config_from_args(args: argparse.Namespace):
    """A TrainConfig from the parsed options."""
    from dataclasses import replace

    from train.augment import AugmentConfig
    from train.config import TrainConfig

    lr0 = args.lr0 if args.lr0 is not None else (0.002 if args.optimizer == "adamw" else 0.01)
    sgd = args.optimizer == "sgd"
    return TrainConfig(
        data=args.data, variant=args.variant, scale=args.scale, imgsz=args.imgsz,
        train_hw=tuple(args.train_hw) if args.train_hw else None, epochs=args.epochs, batch=args.batch,
        nbs=args.nbs, out=args.out, device=args.device, weights=args.weights, seed=args.seed, workers=args.workers,
        cache=not args.no_cache, optimizer=args.optimizer, lr0=lr0, momentum=0.937 if sgd else 0.9,
        warmup_epochs=args.warmup_epochs, warmup_bias_lr=0.1 if sgd else 0.0, ema_tau=args.ema_tau,
        close_mosaic=args.close_mosaic, val_every=args.val_every, sim_train=args.sim_train, sim_val=args.sim_val,
        sim_seed=args.sim_seed, sim_val_seed=args.sim_val_seed, cache_dir=args.cache_dir,
        augment=replace(AugmentConfig(), mosaic=args.mosaic),
    )


def main(args: argparse.Namespace) -> int:
    """Train (or resume), then print where the weights are and the best epoch's figures."""
    require("torch", "train")
    from train.errors import TrainError
    from train.trainer import train

    if args.resume is None and not args.data:
        raise TrainError("--data is required (a YOLO data.yaml, or `sim`) unless --resume is given")
    cfg = config_from_args(args) if args.data else None
    # off a terminal the bar logs a line per 10 % of an epoch, which is what a nohup'd run's log wants
    result = train(cfg, resume=args.resume, show_progress=not args.no_progress, stop_after=args.stop_after)
    print(f"best: {result.best} (epoch {result.best_epoch})")
    print(f"last: {result.last}")
    print(f"log:  {result.log_csv}   curves: {result.curves_png}")
    print(json.dumps({"best": str(result.best), "best_epoch": result.best_epoch, "wall_s": round(result.wall_s, 1),
                      **{k: result.best_metrics.get(k) for k in ("map50", "map50_95", "precision", "recall")}}))
    return 0
