"""INT8 static quantization (QDQ, per-channel weights) with the Detect head kept in FP32, and its agreement check.

Why the head stays FP32: quantizing the Detect head (its three 1x1 convs, the decode and the last Concat)
was measured to collapse the confidences to a handful of distinct values and to move boxes by ~12 px on
average, because one int8 scale must then cover both pixel coordinates (0..640) and scores (0..1).

Agreement is measured on the calibration images themselves: for each image, the K anchors with the highest
FP32 score (obj * cls) are compared between the FP32 and INT8 models. The export is refused when the mean box
corner error or the mean score error of those anchors exceeds the bounds below.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
from onnxruntime import quantization as ortq

from edge_runtime.detector import ModelMeta
from edge_runtime.letterbox import letterbox, to_blob
from edge_runtime.nms import non_max_suppression
from export.calibration import calibration_images
from export.errors import ExportError, Int8AgreementError

log = logging.getLogger("coldpick.export.int8")

TOP_K = 100  # anchors per image compared (best FP32 scores): the ones NMS can turn into detections
INT8_BOX_BOUND_PX = 3.0  # mean |corner delta| over those anchors, input px
INT8_SCORE_BOUND = 0.03  # mean |score delta| over those anchors (scores are 0..1)
DEFAULT_CALIB_COUNT = 32
_DETECT_NODE = re.compile(r"^/model\.(\d+)/")


@dataclass(frozen=True)
class Int8Agreement:
    images: int
    box_mae_px: float  # mean |x1 y1 x2 y2 delta| over the top-K FP32 anchors
    box_max_px: float
    score_mae: float
    score_max: float
    det_match: float | None  # share of FP32 detections (conf >= 0.25) that INT8 reproduces at IoU >= 0.5
    excluded_nodes: int  # Detect-head nodes kept in FP32
    box_bound_px: float = INT8_BOX_BOUND_PX
    score_bound: float = INT8_SCORE_BOUND

    def metadata_props(self) -> dict[str, str]:
        return {
            "int8_calib_images": str(self.images),
            "int8_box_mae_px": f"{self.box_mae_px:.3f}",
            "int8_score_mae": f"{self.score_mae:.4f}",
            "int8_bounds": f"box {self.box_bound_px} px, score {self.score_bound} (mean over top-{TOP_K} anchors)",
        }


class _BlobReader(ortq.CalibrationDataReader):
    def __init__(self, input_name: str, blobs: list[np.ndarray]):
        self._items = iter([{input_name: b} for b in blobs])

    def get_next(self):
        return next(self._items, None)


def detect_head_nodes(proto: onnx.ModelProto) -> list[str]:
    """Names of the nodes the tracer put under the last `model.{i}` (the Detect head)."""
    indices = [int(m.group(1)) for n in proto.graph.node if (m := _DETECT_NODE.match(n.name))]
    if not indices:
        raise ExportError("cannot find the Detect head in the ONNX graph (no /model.N/ node names)")
    head = f"/model.{max(indices)}/"
    return [n.name for n in proto.graph.node if n.name.startswith(head)]


def quantize_int8(fp32_path: Path, calib: str, count: int | None = None) -> Int8Agreement:
    """Replace the FP32 model at `fp32_path` with its INT8 QDQ version, or raise and leave it untouched."""
    from export.onnx_export import session

    meta = ModelMeta.from_onnx(fp32_path)
    images = calibration_images(calib, limit=count or DEFAULT_CALIB_COUNT)
    blobs = [to_blob(letterbox(img, meta.imgsz_hw, color=meta.letterbox_color)[0]) for img in images]
    fp32 = onnx.load(str(fp32_path))
    excluded = detect_head_nodes(fp32)
    input_name = fp32.graph.input[0].name
    q_path = fp32_path.with_name(fp32_path.name + ".int8")
    try:
        ortq.quantize_static(
            str(fp32_path), str(q_path), _BlobReader(input_name, blobs),
            quant_format=ortq.QuantFormat.QDQ, per_channel=True,
            activation_type=ortq.QuantType.QUInt8, weight_type=ortq.QuantType.QInt8,
            nodes_to_exclude=excluded, calibrate_method=ortq.CalibrationMethod.MinMax,
            extra_options={"WeightSymmetric": True, "ActivationSymmetric": False},
        )
        quantized = onnx.load(str(q_path))
        onnx.checker.check_model(quantized, full_check=True)
        del quantized.metadata_props[:]
        props = {p.key: p.value for p in fp32.metadata_props}
        props["precision"] = "int8"
        props["int8_scheme"] = "static QDQ, per-channel int8 weights, uint8 activations, MinMax; Detect head FP32"
        for k, v in props.items():
            entry = quantized.metadata_props.add()
            entry.key, entry.value = k, v
        quantized.producer_name, quantized.producer_version = fp32.producer_name, fp32.producer_version
        onnx.save(quantized, str(q_path))
        agreement = measure_agreement(session(fp32_path), session(q_path), blobs, len(excluded))
        log.info("int8 vs fp32 on %d calibration images: box MAE %.3f px (bound %.1f), score MAE %.4f (bound %.3f)",
                 agreement.images, agreement.box_mae_px, INT8_BOX_BOUND_PX, agreement.score_mae, INT8_SCORE_BOUND)
        if not (agreement.box_mae_px <= INT8_BOX_BOUND_PX and agreement.score_mae <= INT8_SCORE_BOUND):
            raise Int8AgreementError(
                f"INT8 model strays from FP32: box error {agreement.box_mae_px:.2f} px (bound {INT8_BOX_BOUND_PX}), "
                f"score error {agreement.score_mae:.4f} (bound {INT8_SCORE_BOUND}) over the top-{TOP_K} anchors of "
                f"{agreement.images} calibration images; not written"
            )
        os.replace(q_path, fp32_path)
    finally:
        q_path.unlink(missing_ok=True)
    return agreement


def _xyxy(pred: np.ndarray) -> np.ndarray:
    xy, half = pred[:, :2], pred[:, 2:4] / 2
    return np.concatenate((xy - half, xy + half), 1)


def measure_agreement(fp32_sess, int8_sess, blobs: list[np.ndarray], excluded_nodes: int) -> Int8Agreement:
    """Top-K anchor box/score errors and detection reproduction of INT8 against FP32."""
    name = fp32_sess.get_inputs()[0].name
    box_err, score_err, matched, total = [], [], 0, 0
    for blob in blobs:
        a = fp32_sess.run(None, {name: blob})[0]
        b = int8_sess.run(None, {name: blob})[0]
        sa = a[0, :, 4] * a[0, :, 5:].max(1)
        sb = b[0, :, 4] * b[0, :, 5:].max(1)
        top = np.argsort(-sa, kind="stable")[:TOP_K]
        box_err.append(np.abs(_xyxy(a[0, top]) - _xyxy(b[0, top])).mean(1))
        score_err.append(np.abs(sa[top] - sb[top]))
        da = non_max_suppression(a, 0.25, 0.45)[0]
        db = non_max_suppression(b, 0.25, 0.45)[0]
        total += len(da)
        if len(da) and len(db):
            matched += int((_iou(da[:, :4], db[:, :4]).max(1) >= 0.5).sum())
    box_err, score_err = np.concatenate(box_err), np.concatenate(score_err)
    return Int8Agreement(
        images=len(blobs), box_mae_px=float(box_err.mean()), box_max_px=float(box_err.max()),
        score_mae=float(score_err.mean()), score_max=float(score_err.max()),
        det_match=matched / total if total else None, excluded_nodes=excluded_nodes,
    )


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(2)
    area_a = (a[:, 2:] - a[:, :2]).prod(1)
    area_b = (b[:, 2:] - b[:, :2]).prod(1)
    return inter / (area_a[:, None] + area_b[None, :] - inter + 1e-9)
