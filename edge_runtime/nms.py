"""The nms stage: yolov5's non-max suppression in numpy, with truncation counted instead of hidden.

Input is the ONNX output `(B, N, 5+nc)`: x, y, w, h (input px), objectness, class scores. Per image:
score = obj * cls; keep score > conf_thres; xywh -> xyxy; sort by score and keep the best `max_nms`; offset each
class's boxes by cls * MAX_WH so classes never suppress each other (unless agnostic); greedy IoU suppression
(a box is dropped when its IoU with a kept box is > iou_thres); keep the first `max_det`.
Unlike yolov5 there is no time limit: every call runs to the end, and any cut by max_nms or max_det is counted
in the NmsStats passed in (and logged at debug level).

The numpy code here is the definition. With one label per box and no class filter (what the loop runs), the
compiled kernel (edge_runtime.fastpath; `fast=None` takes it where it is built) does the same decode and
greedy suppression in one call: tests/edge_runtime/test_nms.py holds both to the same reference.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from edge_runtime import fastpath

log = logging.getLogger("coldpick.nms")

MAX_WH = 7680  # class offset in px; larger than any input side
MAX_NMS = 30000  # candidates per image that enter the IoU loop, best scores first


@dataclass
class NmsStats:
    """Running counters of what NMS saw and cut; share one across calls to count a whole run."""

    images: int = 0
    candidates: int = 0  # boxes above conf_thres before the max_nms cap
    kept: int = 0
    truncated_max_nms: int = 0  # images whose candidates were cut to max_nms
    truncated_max_det: int = 0  # images whose kept boxes were cut to max_det

    @property
    def truncated(self) -> int:
        return self.truncated_max_nms + self.truncated_max_det


def xywh_to_xyxy(xywh: np.ndarray) -> np.ndarray:
    """(M, 4) centre x, y, width, height -> (M, 4) x1, y1, x2, y2."""
    xyxy = np.empty_like(xywh)
    half = xywh[:, 2:4] / 2
    xyxy[:, 0:2] = xywh[:, 0:2] - half
    xyxy[:, 2:4] = xywh[:, 0:2] + half
    return xyxy


def nms_boxes(xyxy: np.ndarray, scores: np.ndarray, iou_thres: float) -> np.ndarray:
    """Greedy NMS like torchvision.ops.nms: indices of kept boxes, best score first.

    OpenCV's NMSBoxes is the same greedy rule (stable sort by score, a box is dropped when its IoU with a
    kept one is > iou_thres, an undefined IoU keeps it): 0.11 against 0.28 ms for the numpy loop on a sim
    frame's 278 candidates. tests/edge_runtime/test_nms.py checks it against a reference loop.
    """
    xyxy = np.asarray(xyxy, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    wh = xyxy[:, 2:4] - xyxy[:, :2]
    # An empty box has an undefined IoU with every box, so torchvision keeps it and it suppresses nothing;
    # NMSBoxes would call two empty boxes identical. They skip NMSBoxes and rejoin in score order.
    solid = np.flatnonzero((wh > 0).all(axis=1))
    kept = solid
    if len(solid):
        # NMSBoxes keeps scores above a threshold >= 0; shifted to >= 1, every box is kept in the same order.
        s = scores[solid]
        kept = solid[np.asarray(cv2.dnn.NMSBoxes(np.concatenate((xyxy[solid, :2], wh[solid]), axis=1),
                                                 s - s.min() + 1.0, 0.0, float(iou_thres)), np.int64).reshape(-1)]
    if len(solid) < len(xyxy):
        kept = np.concatenate((kept, np.setdiff1d(np.arange(len(xyxy)), solid)))
        kept = kept[np.argsort(-scores[kept], kind="stable")]
    return kept.astype(np.int64)


def non_max_suppression(
    raw: np.ndarray,
    conf_thres: float = 0.25,
    iou_thres: float = 0.45,
    classes: list[int] | None = None,
    agnostic: bool = False,
    max_det: int = 300,
    multi_label: bool = False,
    max_nms: int = MAX_NMS,
    stats: NmsStats | None = None,
    fast: bool | None = None,
) -> list[np.ndarray]:
    """(B, N, 5+nc) raw predictions -> per image (M, 6) float32 x1, y1, x2, y2, conf, cls in input px."""
    if not (0 <= conf_thres <= 1 and 0 <= iou_thres <= 1):
        raise ValueError(f"thresholds must be in [0, 1], got conf={conf_thres} iou={iou_thres}")
    raw = np.asarray(raw)
    if raw.ndim != 3 or raw.shape[2] < 6:
        raise ValueError(f"expected (B, N, 5+nc) predictions, got shape {raw.shape}")
    stats = stats if stats is not None else NmsStats()
    nc = raw.shape[2] - 5
    multi_label = multi_label and nc > 1
    kernels = fastpath.use(fast) if not multi_label and classes is None else None
    out = []
    if kernels is not None:
        for x in raw:
            stats.images += 1
            out.append(_one_image_compiled(kernels, x, conf_thres, iou_thres, agnostic, max_det, max_nms, stats))
        return out
    with np.errstate(invalid="ignore", divide="ignore"):
        for x in raw:
            stats.images += 1
            out.append(_one_image(x, nc, conf_thres, iou_thres, classes, agnostic, max_det, multi_label, max_nms,
                                  stats))
    return out


def _one_image_compiled(kernels, x, conf_thres, iou_thres, agnostic, max_det, max_nms, stats) -> np.ndarray:
    dets = np.empty((max_det, 6), np.float32)
    kept, candidates, cut_nms, cut_det = kernels.nms(np.ascontiguousarray(x, np.float32), conf_thres, iou_thres,
                                                     max_nms, max_det, agnostic, dets)
    stats.candidates += candidates
    stats.kept += kept
    if cut_nms:
        stats.truncated_max_nms += 1
        log.debug("nms: %d candidates cut to max_nms=%d", candidates, max_nms)
    if cut_det:
        stats.truncated_max_det += 1
        log.debug("nms: detections cut to max_det=%d", max_det)
    return dets[:kept]


def _one_image(x, nc, conf_thres, iou_thres, classes, agnostic, max_det, multi_label, max_nms, stats) -> np.ndarray:
    x = x.take(np.flatnonzero(x[:, 4] > conf_thres), axis=0).astype(np.float32, copy=False)  # objectness first
    if not len(x):
        return np.zeros((0, 6), np.float32)
    scores = x[:, 5:] * x[:, 4:5]  # (n, nc) obj * cls
    box = xywh_to_xyxy(x[:, :4])
    if multi_label:
        i, j = np.nonzero(scores > conf_thres)
        dets = np.concatenate((box[i], scores[i, j, None], j[:, None].astype(np.float32)), 1)
    else:
        j = scores.argmax(1)
        conf = scores[np.arange(len(scores)), j]
        dets = np.concatenate((box, conf[:, None], j[:, None].astype(np.float32)), 1)[conf > conf_thres]
    if classes is not None:
        dets = dets[np.isin(dets[:, 5], np.asarray(classes, dtype=np.float32))]
    stats.candidates += len(dets)
    if not len(dets):
        return np.zeros((0, 6), np.float32)
    order = np.argsort(-dets[:, 4], kind="stable")
    if len(order) > max_nms:
        stats.truncated_max_nms += 1
        log.debug("nms: %d candidates cut to max_nms=%d", len(order), max_nms)
        order = order[:max_nms]
    dets = dets[order]
    offset = 0 if agnostic else dets[:, 5:6] * MAX_WH
    keep = nms_boxes(dets[:, :4] + offset, dets[:, 4], iou_thres)
    if len(keep) > max_det:
        stats.truncated_max_det += 1
        log.debug("nms: %d detections cut to max_det=%d", len(keep), max_det)
        keep = keep[:max_det]
    stats.kept += len(keep)
    return dets[keep]
