"""Run a torch model exactly like the edge runtime runs an ONNX one: its letterbox, the model, its numpy NMS.

    p = TorchPredictor(model, imgsz=416)
    dets, timing = p.detect(img_bgr, conf_thres=0.001, iou_thres=0.6, max_det=300)   # as Detector.detect

Training-time validation and `coldpick eval --model x.pt` both go through this, so a .pt and its exported
.onnx are measured by the same pre- and post-processing.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from edge_runtime.detector import DetectTiming
from edge_runtime.letterbox import letterbox, to_blob
from edge_runtime.nms import NmsStats, non_max_suppression
from train.augment import PAD_COLOR
from train.dataset import ImageSet, labels_to_px
from train.metrics import ImageResult


class TorchPredictor:
    """A DetectionModel behind the runtime's Detector interface (detect -> dets in source pixels, timings)."""

    def __init__(self, model: torch.nn.Module, imgsz: int | tuple[int, int], device: torch.device | str = "cpu"):
        self.model = model
        self.device = torch.device(device)
        self.shape_hw = (imgsz, imgsz) if isinstance(imgsz, int) else tuple(imgsz)
        self.stride = int(max(model.detect.strides))
        self.nms_stats = NmsStats()

    @torch.no_grad()
    def detect(self, img_bgr: np.ndarray, conf_thres: float = 0.25, iou_thres: float = 0.45, max_det: int = 300):
        """(M, 6) x1, y1, x2, y2, conf, cls in img_bgr's pixels, and the stage timings."""
        was_training = self.model.training
        self.model.eval()
        t0 = time.monotonic()
        padded, lb = letterbox(img_bgr, self.shape_hw, color=PAD_COLOR, stride=self.stride, auto=False)
        blob = to_blob(padded)
        t1 = time.monotonic()
        raw = self.model(torch.from_numpy(blob).to(self.device)).float().cpu().numpy()
        t2 = time.monotonic()
        truncated_before, candidates_before = self.nms_stats.truncated, self.nms_stats.candidates
        dets = non_max_suppression(raw, conf_thres, iou_thres, max_det=max_det, stats=self.nms_stats)[0]
        dets = lb.boxes_to_source(dets)
        t3 = time.monotonic()
        self.model.train(was_training)
        return dets, DetectTiming((t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3,
                                  self.nms_stats.candidates - candidates_before,
                                  self.nms_stats.truncated > truncated_before)


def predict_imageset(predictor, data: ImageSet, conf_thres: float = 0.001, iou_thres: float = 0.6,
                     max_det: int = 300) -> list[ImageResult]:
    """Detections and ground truth of every image of a split, in the pixels of the images as loaded."""
    results = []
    for i in range(len(data)):
        img = data.image(i)
        dets, _ = predictor.detect(img, conf_thres, iou_thres, max_det)
        results.append(ImageResult(dets, labels_to_px(data.labels[i], img.shape[1], img.shape[0])))
    return results
