"""What a user would otherwise run, timed on the same ONNX file and the same frames as the coldpick loop.

- bare_ort: `session.run` alone on a prepared input, ONNX Runtime configured as the Detector is (2 intra-op
  threads, sequential, all graph optimisations). Nothing can be faster with this runtime: it is the floor.
- opencv_dnn: a second runtime. `cv2.dnn.readNetFromONNX`, `cv2.dnn.blobFromImage` on the letterboxed image,
  `net.forward()`, then the yolov5 decode and `cv2.dnn.NMSBoxes`; cv2.setNumThreads(threads).
- naive: the same model as a newcomer would write it from the yolov5 tutorials: a default
  `ort.InferenceSession(path)` (no thread or optimisation settings), a new padded canvas, float64 maths and a
  fresh input array on every frame, and NMS as a Python loop over the candidates.

Each peer's timed span is letterbox -> inference -> NMS (bare_ort: inference only), per frame, after warm-up.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

from edge_runtime.detector import Detector
from edge_runtime.letterbox import letterbox, to_blob

PEERS = ("bare_ort", "opencv_dnn", "naive")


def detections_per_image(fn, images: list[np.ndarray]) -> list[int]:
    """How many detections a peer's detect function finds on each image (to show it does the same work)."""
    return [len(fn(img)) for img in images]


def _timed(fn, inputs: list, n: int, warmup: int) -> list[float]:
    for i in range(warmup):
        fn(inputs[i % len(inputs)])
    out = []
    for i in range(n):
        t0 = time.monotonic()
        fn(inputs[i % len(inputs)])
        out.append((time.monotonic() - t0) * 1e3)
    return out


class BareOrt:
    """`session.run` alone on prepared (1, 3, H, W) inputs of the frames; `run(n)` adds n timings to `ms`."""

    def __init__(self, model_path: Path, images: list[np.ndarray], threads: int, warmup: int):
        self.detector = Detector(model_path, threads=threads)
        meta = self.detector.meta
        self.blobs = [to_blob(letterbox(img, meta.imgsz_hw, color=meta.letterbox_color)[0]) for img in images]
        self.warmup = warmup
        self.ms: list[float] = []
        self.cpu_ms: list[float] = []  # process CPU time per inference (all of ORT's threads)

    def run(self, n: int) -> list[float]:
        """Time n more inferences (the first call warms up first)."""
        def infer(blob: np.ndarray) -> None:
            c0 = time.process_time()
            self.detector.infer(blob)
            self.cpu_ms.append((time.process_time() - c0) * 1e3)

        first = not self.ms
        self.ms += _timed(infer, self.blobs, n, self.warmup if first else 0)
        if first:
            del self.cpu_ms[:self.warmup]
        return self.ms


def opencv_dnn(model_path: Path, images: list[np.ndarray], n: int, warmup: int, threads: int,
               conf_thres: float = 0.25, iou_thres: float = 0.45) -> tuple[list[float], list[int]]:
    """ms per frame through OpenCV's DNN module (letterbox, blobFromImage, forward, decode, NMSBoxes), and
    the detections per image."""
    meta = Detector(model_path, threads=1).meta
    cv2.setNumThreads(threads)
    net = cv2.dnn.readNetFromONNX(str(model_path))  # CPU, OpenCV's own backend: the defaults

    def detect(img: np.ndarray) -> np.ndarray:
        padded, _lb = letterbox(img, meta.imgsz_hw, color=meta.letterbox_color)
        net.setInput(cv2.dnn.blobFromImage(padded, 1 / 255, swapRB=True))
        raw = net.forward()[0]  # (N, 5 + nc)
        scores = raw[:, 4] * raw[:, 5:].max(1)
        keep = scores > conf_thres
        xywh, scores = raw[keep, :4], scores[keep]
        boxes = np.column_stack((xywh[:, 0] - xywh[:, 2] / 2, xywh[:, 1] - xywh[:, 3] / 2, xywh[:, 2], xywh[:, 3]))
        idx = cv2.dnn.NMSBoxes(boxes.tolist(), scores.tolist(), conf_thres, iou_thres)
        return boxes[np.asarray(idx, dtype=int).reshape(-1)]

    return _timed(detect, images, n, warmup), detections_per_image(detect, images)


def naive(model_path: Path, images: list[np.ndarray], n: int, warmup: int,
          conf_thres: float = 0.25, iou_thres: float = 0.45) -> tuple[list[float], list[int]]:
    """ms per frame of the tutorial-style pipeline described in the module docstring, and its detections
    per image."""
    session = ort.InferenceSession(str(model_path), providers=["CPUExecutionProvider"])
    inp = session.get_inputs()[0]
    size_h, size_w = int(inp.shape[2]), int(inp.shape[3])

    def detect(img: np.ndarray) -> list[list[float]]:
        h, w = img.shape[:2]
        r = min(size_h / h, size_w / w)
        resized = cv2.resize(img, (int(round(w * r)), int(round(h * r))))
        canvas = np.full((size_h, size_w, 3), 114, dtype=np.uint8)
        top, left = (size_h - resized.shape[0]) // 2, (size_w - resized.shape[1]) // 2
        canvas[top:top + resized.shape[0], left:left + resized.shape[1]] = resized
        x = canvas[:, :, ::-1].transpose(2, 0, 1) / 255.0
        x = np.expand_dims(x, 0).astype(np.float32)
        pred = session.run(None, {inp.name: x})[0][0]
        cands = []
        for row in pred:
            score = row[4] * row[5:].max()
            if score > conf_thres:
                cx, cy, bw, bh = row[:4]
                cands.append([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2, score])
        cands.sort(key=lambda c: -c[4])
        kept: list[list[float]] = []
        for c in cands:
            if all(_iou(c, k) <= iou_thres for k in kept):
                kept.append(c)
        return kept

    return _timed(detect, images, n, warmup), detections_per_image(detect, images)


def _iou(a: list[float], b: list[float]) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0
