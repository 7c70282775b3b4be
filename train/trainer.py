"""The training loop: yolov5's recipe on any device, with EMA, warm-up + cosine LR, clipping, seeds and resume.

    result = train(TrainConfig(data="sim", epochs=30, out="runs/x"))     # -> TrainResult
    result.best, result.last (checkpoints that carry their config), result.log_csv, result.curves_png

Outputs in `out/`: `weights/last.pt` (EMA weights plus the full training state, for --resume),
`weights/best.pt` (EMA weights of the epoch with the best fitness 0.1 mAP50 + 0.9 mAP50-95, as yolov5),
`results.csv` (one row per epoch), `config.json`, `curves.png`, and `train.log` lines via logging.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import random
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from edge_runtime.progress import Progress
from train.config import TrainConfig
from train.data_source import resolve_data
from train.dataset import ImageSet
from train.device import select_device
from train.errors import TrainError
from train.loader import TrainSamples, make_loader
from train.loss import DetectionLoss
from train.optim import LRSchedule, ModelEMA, build_optimizer

log = logging.getLogger("coldpick.train")

CSV_FIELDS = ["epoch", "lr", "box_loss", "obj_loss", "cls_loss", "precision", "recall", "map50", "map50_95",
              "fn_rate", "fp_rate", "epoch_s", "images_per_s", "elapsed_s"]


@dataclass
class TrainResult:
    best: Path
    last: Path
    log_csv: Path
    curves_png: Path
    best_epoch: int
    best_metrics: dict
    wall_s: float


def fitness(row: dict) -> float:
    """yolov5's model-selection score."""
    return 0.1 * row["map50"] + 0.9 * row["map50_95"]


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)




def train(cfg: TrainConfig | None, resume: str | Path | None = None, show_progress: bool = True,
          stop_after: int | None = None) -> TrainResult:
    """Run (or resume) one training run; on resume the run's own saved config is used, cfg may be None.

    stop_after: train at most this many epochs in this call, then return with last.pt ready for resume (the
    schedule still spans cfg.epochs, so stop + resume gives the same weights as one uninterrupted run).
    """
    if stop_after is not None and stop_after < 1:
        raise TrainError(f"--stop-after {stop_after}: must be >= 1")
    t_start = time.monotonic()
    state = None
    if resume is not None:
        state, cfg = _load_resume(Path(resume))
    if cfg is None:
        raise TrainError("no training config and nothing to resume")
    cfg.check()
    out = Path(cfg.out)
    (out / "weights").mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    device = select_device(cfg.device)
    seed_everything(cfg.seed)
    spec = resolve_data(cfg)
    log.info("data %s: %d train / %d val images, nc=%d %s", spec.tag, len(spec.train), len(spec.val), spec.nc,
             list(spec.names))
    train_set = ImageSet(spec.train, spec.nc, cfg.imgsz, cache=cfg.cache)
    val_set = ImageSet(spec.val, spec.nc, cfg.imgsz, cache=cfg.cache)
    if train_set.instances == 0:
        raise TrainError(f"{spec.yaml_path}: the training split has {len(train_set)} images but no labelled objects")

    from models.checkpoint import save_checkpoint
    from models.yolo import build_model

    model = build_model(cfg.variant, cfg.scale, nc=spec.nc, names=list(spec.names))
    if cfg.weights and state is None:
        _load_initial_weights(model, cfg)
    model = model.to(device)
    loss_fn = DetectionLoss(model.detect.anchors.detach().clone(), spec.nc, model.spec.box_loss, cfg.imgsz, cfg.gains)
    opt = build_optimizer(model, cfg)
    ema = ModelEMA(model, cfg.ema_decay, cfg.ema_tau)
    samples = TrainSamples(train_set, cfg.canvas_hw, cfg.augment, cfg.seed)
    nb = math.ceil(len(samples) / cfg.batch)
    sched = LRSchedule(cfg, nb)
    accumulate_final = max(round(cfg.nbs / cfg.batch), 1)
    start_epoch, best_fit, history = 0, -1.0, []
    if state is not None:
        model.load_state_dict(state["model"])
        ema.ema.load_state_dict(state["ema"])
        ema.updates = int(state["ema_updates"])
        opt.load_state_dict(state["optimizer"])
        start_epoch, best_fit, history = int(state["epoch"]) + 1, float(state["best_fitness"]), list(state["history"])
        torch.set_rng_state(state["torch_rng"])
        log.info("resumed %s at epoch %d of %d", resume, start_epoch, cfg.epochs)
    if start_epoch >= cfg.epochs:
        raise TrainError(f"{resume}: run already finished ({cfg.epochs} epochs); nothing to resume")
    use_amp = device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    log.info("training %s-%s (box loss %s) on %s: %d epochs x %d batches of %d, canvas %s, accumulate %d",
             cfg.variant, cfg.scale, model.spec.box_loss, device, cfg.epochs, nb, cfg.batch, cfg.canvas_hw,
             accumulate_final)
    csv_path = out / "results.csv"
    if state is None:
        with open(csv_path, "w", newline="") as f:
            csv.DictWriter(f, CSV_FIELDS).writeheader()
    last_step = start_epoch * nb - 1
    best_path, last_path = out / "weights" / "best.pt", out / "weights" / "last.pt"
    end_epoch = cfg.epochs if stop_after is None else min(cfg.epochs, start_epoch + stop_after)
    for epoch in range(start_epoch, end_epoch):
        t_epoch = time.monotonic()
        closing = cfg.close_mosaic and epoch >= cfg.epochs - cfg.close_mosaic
        samples.set_epoch(epoch, mosaic=False if closing else None)
        loader = make_loader(samples, cfg.batch, cfg.seed + epoch, cfg.workers)
        model.train()
        mean_parts = torch.zeros(3)
        bar = Progress(nb, label=f"epoch {epoch + 1}/{cfg.epochs}", enabled=show_progress)
        lr = 0.0
        for i, (imgs, targets) in enumerate(loader):
            it = epoch * nb + i
            lr = sched.apply(opt, it)
            accumulate = max(1, round(float(np.interp(it, [0, sched.warmup], [1, accumulate_final]))))
            imgs = imgs.to(device, non_blocking=True).float() / 255
            with torch.autocast(device_type=device.type, enabled=use_amp):
                preds = model(imgs)
            loss, parts = loss_fn([p.float() for p in preds], targets.to(device))
            if not torch.isfinite(loss):
                raise TrainError(f"loss became {loss.item()} at epoch {epoch + 1}, batch {i + 1}; "
                                 "lower --lr0 or check the labels")
            scaler.scale(loss).backward()
            if it - last_step >= accumulate:
                scaler.unscale_(opt)
                torch.nn.utils.clip_grad_norm_(model.parameters(), max_norm=cfg.grad_clip)
                scaler.step(opt)
                scaler.update()
                opt.zero_grad(set_to_none=True)
                ema.update(model)
                last_step = it
            mean_parts = (mean_parts * i + parts.cpu()) / (i + 1)
            bar.update()
        bar.close()
        train_s = time.monotonic() - t_epoch
        row = {"epoch": epoch + 1, "lr": lr, "box_loss": mean_parts[0].item(), "obj_loss": mean_parts[1].item(),
               "cls_loss": mean_parts[2].item()}
        final = epoch == cfg.epochs - 1
        if final or (epoch + 1) % cfg.val_every == 0:
            from train.predict import TorchPredictor, predict_imageset
            from train.metrics import evaluate

            m = evaluate(predict_imageset(TorchPredictor(ema.ema, cfg.imgsz, device), val_set), spec.nc,
                         conf_thres=cfg.conf_thres, max_det=300)
            row.update(precision=m.precision, recall=m.recall, map50=m.map50, map50_95=m.map50_95,
                       fn_rate=m.fn_rate, fp_rate=m.fp_rate)
        else:
            row.update(precision=math.nan, recall=math.nan, map50=math.nan, map50_95=math.nan,
                       fn_rate=math.nan, fp_rate=math.nan)
        row.update(epoch_s=time.monotonic() - t_epoch, images_per_s=len(samples) / train_s,
                   elapsed_s=(history[-1]["elapsed_s"] if history else 0.0) + time.monotonic() - t_epoch)
        history.append(row)
        with open(csv_path, "a", newline="") as f:
            csv.DictWriter(f, CSV_FIELDS).writerow(row)
        log.info("epoch %d/%d  loss box %.4f obj %.4f  P %.3f R %.3f mAP50 %.4f mAP50-95 %.4f  %.0f s (%.1f img/s)",
                 epoch + 1, cfg.epochs, row["box_loss"], row["obj_loss"], row["precision"], row["recall"],
                 row["map50"], row["map50_95"], row["epoch_s"], row["images_per_s"])
        imgsz_hw = (cfg.imgsz, cfg.imgsz)
        fit = fitness(row) if not math.isnan(row["map50"]) else -1.0
        if fit > best_fit:
            best_fit = fit
            save_checkpoint(best_path, ema.ema, imgsz=imgsz_hw, data=spec.tag,
                            extra={"epoch": epoch + 1, "metrics": _clean(row), "train_config": cfg.to_dict()})
        train_state = {"epoch": epoch, "model": model.state_dict(), "ema": ema.ema.state_dict(),
                       "ema_updates": ema.updates, "optimizer": opt.state_dict(), "best_fitness": best_fit,
                       "history": [_clean(h) for h in history], "torch_rng": torch.get_rng_state()}
        save_checkpoint(last_path, ema.ema, imgsz=imgsz_hw, data=spec.tag,
                        extra={"epoch": epoch + 1, "metrics": _clean(row), "train_config": cfg.to_dict(),
                               "train_state": train_state})
        _write_curves(history, out / "curves.png")
    wall = time.monotonic() - t_start
    validated = [h for h in history if h["map50"] is not None and not math.isnan(h["map50"])]
    if end_epoch < cfg.epochs:
        log.info("stopped after epoch %d of %d as asked; continue with --resume %s", end_epoch, cfg.epochs,
                 last_path)
        best_row = max(validated, key=fitness) if validated else {"epoch": 0}
        return TrainResult(best_path, last_path, csv_path, out / "curves.png", best_row["epoch"], _clean(best_row),
                           wall)
    if not best_path.exists():  # no epoch was validated (cannot happen: the final epoch always is)
        raise TrainError("no validated epoch; nothing to save as best.pt")
    best_row = max(validated, key=fitness)
    summary = {"best_epoch": best_row["epoch"], "best": _clean(best_row), "wall_s": wall, "epochs": cfg.epochs,
               "train_images": len(train_set), "val_images": len(val_set), "data": spec.tag}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    log.info("done in %.0f s; best epoch %d: mAP50 %.4f mAP50-95 %.4f -> %s", wall, best_row["epoch"],
             best_row["map50"], best_row["map50_95"], best_path)
    return TrainResult(best_path, last_path, csv_path, out / "curves.png", best_row["epoch"], _clean(best_row), wall)


def _clean(row: dict) -> dict:
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}


def _load_initial_weights(model, cfg: TrainConfig) -> None:
    """Start from --weights: every tensor whose name and shape match (with another nc, the head starts fresh)."""
    from models.checkpoint import load_checkpoint

    ck = load_checkpoint(cfg.weights)
    if (ck.config.variant, ck.config.scale) != (cfg.variant, cfg.scale):
        raise TrainError(f"--weights {cfg.weights} holds {ck.config.variant}-{ck.config.scale}, but "
                         f"--variant {cfg.variant} --scale {cfg.scale} was asked for")
    own = model.state_dict()
    theirs = {k: v for k, v in ck.model.state_dict().items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(theirs, strict=False)
    log.info("initial weights from %s: %d of %d tensors (dataset %s)", cfg.weights, len(theirs), len(own),
             ck.config.data)


def _load_resume(path: Path):
    """The training state in a last.pt and the config the run was started with."""
    from models.checkpoint import load_checkpoint

    ck = load_checkpoint(path)
    extra = ck.extra
    if "train_state" not in extra or "train_config" not in extra:
        raise TrainError(f"--resume {path}: not a last.pt with training state (best.pt and shipped weights "
                         "carry weights only)")
    return extra["train_state"], TrainConfig.from_dict(extra["train_config"])


def _write_curves(history: list[dict], path: Path) -> None:
    from train.plots import plot_training_curves

    plot_training_curves(history, path)
