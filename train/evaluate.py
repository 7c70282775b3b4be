"""Evaluate a .pt checkpoint or an .onnx model on a dataset split: accuracy, latency and a PR-curve PNG.

An .onnx model runs through the edge runtime's own Detector (its letterbox, ONNX Runtime with `threads`
intra-op threads, its numpy NMS), so the figures are those of what ships. A .pt runs the same letterbox and
NMS around the torch model (train.predict). Images are read at full resolution, as the camera gives them.
mAP uses every detection above conf 0.001 after NMS at IoU 0.6 (yolov5's val settings); precision, recall
and the FN/FP rates are taken at the operating threshold `conf_thres` (the runtime's default 0.25).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge_runtime.progress import Progress
from train.dataset import DataSpec, label_path, labels_to_px, read_image, read_labels
from train.errors import TrainError
from train.metrics import ImageResult, Metrics, evaluate

log = logging.getLogger("coldpick.eval")

MAP_CONF = 0.001  # keep low-confidence detections: mAP integrates over every threshold
MAP_IOU = 0.6  # NMS IoU for evaluation, as yolov5's val.py
MAX_DET = 300
WARMUP_RUNS = 3


@dataclass
class EvalReport:
    model: str
    kind: str  # "onnx" or "pt"
    precision_kind: str  # "fp32" / "int8" for ONNX, "fp32" for torch
    data: str
    split: str
    threads: int
    metrics: Metrics
    latency_ms: dict  # stage -> {"mean", "p50", "p95"}
    pr_png: Path | None

    def summary(self) -> dict:
        """The JSON object `coldpick eval --json` prints."""
        out = {"model": self.model, "kind": self.kind, "model_precision": self.precision_kind, "data": self.data,
               "split": self.split, "threads": self.threads}
        out.update(self.metrics.summary())
        out["latency_ms"] = self.latency_ms
        out["pr_curve_png"] = str(self.pr_png) if self.pr_png else None
        return out


def open_model(path: Path, threads: int, device: str = "cpu"):
    """A Detector (.onnx) or a TorchPredictor (.pt), both with detect(img) -> dets, timing; and its description."""
    if not path.is_file():
        raise TrainError(f"--model {path}: no such file")
    if path.suffix == ".onnx":
        from edge_runtime.detector import Detector

        det = Detector(path, threads=threads)
        return det, {"kind": "onnx", "nc": det.meta.nc, "names": list(det.meta.names),
                     "precision": det.meta.precision, "imgsz": det.meta.imgsz_hw}
    if path.suffix == ".pt":
        import torch

        from models.checkpoint import load_checkpoint
        from train.device import select_device
        from train.predict import TorchPredictor

        torch.set_num_threads(threads)
        ck = load_checkpoint(path)
        dev = select_device(device)
        pred = TorchPredictor(ck.model.to(dev).eval(), ck.config.imgsz, dev)
        return pred, {"kind": "pt", "nc": ck.config.nc, "names": list(ck.config.names), "precision": "fp32",
                      "imgsz": ck.config.imgsz}
    raise TrainError(f"--model {path}: expected a .pt checkpoint or an .onnx model")


def _stats(values: list[float]) -> dict:
    a = np.asarray(values, dtype=np.float64)
    if not len(a):
        return {"mean": None, "p50": None, "p95": None}
    return {"mean": float(a.mean()), "p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95))}


def evaluate_model(model_path: str | Path, spec: DataSpec, split: str = "val", conf_thres: float = 0.25,
                   threads: int = 2, device: str = "cpu", out_dir: str | Path | None = None,
                   max_images: int | None = None, show_progress: bool = True) -> EvalReport:
    """Run the model over a split and measure it; writes `pr_curve.png` into out_dir when given."""
    path = Path(model_path)
    images = list(spec.val if split == "val" else spec.train)
    if max_images:
        images = images[:max_images]
    labels = [read_labels(label_path(p), spec.nc) for p in images]  # a bad label fails now, not mid-run
    predictor, info = open_model(path, threads, device)
    if info["nc"] != spec.nc:
        raise TrainError(f"--model {path} has {info['nc']} classes but {spec.yaml_path} has nc={spec.nc}")
    first = read_image(images[0])
    for _ in range(WARMUP_RUNS):  # allocation and kernel selection do not belong in the latency
        predictor.detect(first, MAP_CONF, MAP_IOU, MAX_DET)
    results: list[ImageResult] = []
    timings = {"letterbox": [], "infer": [], "nms": [], "total": []}
    bar = Progress(len(images), label=f"eval {path.name}", enabled=show_progress)
    for p, labels_n in zip(images, labels):
        img = read_image(p)
        t0 = time.monotonic()
        dets, timing = predictor.detect(img, MAP_CONF, MAP_IOU, MAX_DET)
        total = (time.monotonic() - t0) * 1e3
        timings["letterbox"].append(timing.letterbox_ms)
        timings["infer"].append(timing.infer_ms)
        timings["nms"].append(timing.nms_ms)
        timings["total"].append(total)
        gts = labels_to_px(labels_n, img.shape[1], img.shape[0])
        results.append(ImageResult(np.asarray(dets, np.float64).reshape(-1, 6), gts))
        bar.update()
    bar.close()
    metrics = evaluate(results, spec.nc, conf_thres=conf_thres, max_det=MAX_DET)
    pr_png = None
    if out_dir is not None:
        from train.plots import plot_pr_curve

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        pr_png = plot_pr_curve(metrics.pr_recall, metrics.pr_precision, info["names"], metrics.ap50_per_class,
                               out / f"pr_curve_{path.stem}.png",
                               f"{path.name} on {spec.tag} {split} ({metrics.images} images)")
    return EvalReport(str(path), info["kind"], info["precision"], spec.tag, split, threads, metrics,
                      {k: _stats(v) for k, v in timings.items()}, pr_png)
