"""The detector: letterbox -> ONNX Runtime -> NMS, with boxes mapped back to the caller's image pixels.

    det = Detector("models/weights/coldpick-all-n-384x640.onnx", threads=2)
    dets, timing = det.detect(left_rect, conf_thres=0.25, iou_thres=0.45, max_det=300)
    # dets: (M, 6) float32 x1, y1, x2, y2 (left_rect px), conf, cls; timing.letterbox_ms / infer_ms / nms_ms
    det.meta.names, det.meta.imgsz_hw, det.nms_stats.truncated

Everything the runtime needs to know about the model comes from the ONNX `metadata_props` (ModelMeta). A
yolov5-exported file carries only `stride` and `names`; the rest then falls back to yolov5's conventions
(input size from the graph's input shape, letterbox grey 114) and `meta.bare` is True.
"""

from __future__ import annotations

import ast
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import onnxruntime as ort
from onnxruntime.capi import onnxruntime_pybind11_state as ort_state

from edge_runtime.letterbox import BlobWriter
from edge_runtime.model_files import ModelFileError
from edge_runtime.nms import NmsStats, non_max_suppression

log = logging.getLogger("coldpick.detector")

OUTPUT_LAYOUT = "yolov5:(1,N,5+nc):xywh_px,obj,cls"  # the only layout this runtime decodes
METADATA_FORMAT = "1"  # bump when the meaning of a key changes
DEFAULT_IMGSZ = 640  # yolov5's default, for a bare model with a dynamic input
DEFAULT_COLOR = (114, 114, 114)  # yolov5's letterbox grey
BOX_KINDS = ("front-face", "carton")  # what a detection boxes: the carton's front face, or all of it that shows
_ORT_ERRORS = (ort_state.Fail, ort_state.InvalidProtobuf, ort_state.InvalidGraph, ort_state.InvalidArgument,
               ort_state.NoSuchFile, ort_state.NotImplemented, ort_state.RuntimeException)


@dataclass(frozen=True)
class ModelMeta:
    """What an ONNX model says about itself (metadata_props), checked against its graph."""

    names: tuple[str, ...]
    stride: int  # largest stride: input sides must be multiples of it
    imgsz_hw: tuple[int, int]  # (H, W) input the model expects
    letterbox_color: tuple[int, int, int] = DEFAULT_COLOR
    output_layout: str = OUTPUT_LAYOUT
    variant: str = "unknown"
    scale: str = "unknown"
    dataset: str = "unknown"
    source_sha256: str = ""
    coldpick_version: str = ""
    precision: str = "fp32"  # "fp32" or "int8" (static QDQ)
    boxes: str = "carton"  # BOX_KINDS; a model that does not say boxes whole cartons (yolov5, SCD-style labels)
    dynamic: bool = False  # input H, W are symbolic in the graph
    bare: bool = False  # only yolov5's stride + names were present
    extra: dict = field(default_factory=dict)  # any other metadata_props, verbatim (parity figures, ...)

    @property
    def nc(self) -> int:
        return len(self.names)

    def to_metadata_props(self) -> dict[str, str]:
        """The metadata_props the exporter writes. `stride` and `names` use yolov5's spelling, so yolov5 reads them."""
        props = {
            "coldpick_format": METADATA_FORMAT,
            "stride": str(self.stride),
            "names": repr(dict(enumerate(self.names))),
            "imgsz": json.dumps(list(self.imgsz_hw)),
            "letterbox_color": json.dumps(list(self.letterbox_color)),
            "output_layout": self.output_layout,
            "variant": self.variant,
            "scale": self.scale,
            "dataset": self.dataset,
            "source_sha256": self.source_sha256,
            "coldpick_version": self.coldpick_version,
            "precision": self.precision,
            "boxes": self.boxes,
        }
        props.update({k: str(v) for k, v in self.extra.items()})
        return props

    @classmethod
    def from_onnx(cls, path: str | Path) -> ModelMeta:
        """Read and check the metadata of an ONNX file (opens it with ONNX Runtime, without optimizing)."""
        so = ort.SessionOptions()
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
        return cls.from_session(_open_session(path, so), path)

    @classmethod
    def from_session(cls, session: ort.InferenceSession, where: str | Path) -> ModelMeta:
        """Read the metadata of an open session, falling back to yolov5's defaults for bare files."""
        props = dict(session.get_modelmeta().custom_metadata_map)
        inputs, outputs = session.get_inputs(), session.get_outputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4:
            raise ModelFileError(f"{where}: expected one (1, 3, H, W) input, got {[i.shape for i in inputs]}")
        in_shape, out_shape = inputs[0].shape, outputs[0].shape
        if len(out_shape) != 3:  # before anything reads out_shape[2]
            raise ModelFileError(f"{where}: output shape {out_shape}, expected (1, N, 5+nc)")
        if in_shape[1] not in (3, "3") and isinstance(in_shape[1], int):
            raise ModelFileError(f"{where}: input has {in_shape[1]} channels, expected 3")
        dynamic = not all(isinstance(d, int) for d in in_shape[2:])
        bare = "coldpick_format" not in props
        names = _parse_names(props.get("names"), out_shape, where)
        stride = _parse_int(props.get("stride", "32"), "stride", where)
        if bare:
            if "stride" not in props:
                log.warning("%s: no stride in metadata, assuming 32", where)
            imgsz = (DEFAULT_IMGSZ, DEFAULT_IMGSZ) if dynamic else (int(in_shape[2]), int(in_shape[3]))
            meta = cls(names, stride, imgsz, dynamic=dynamic, bare=True, precision="unknown")
        else:
            known = {"coldpick_format", "stride", "names", "imgsz", "letterbox_color", "output_layout", "variant",
                     "scale", "dataset", "source_sha256", "coldpick_version", "precision", "boxes"}
            if props["coldpick_format"] != METADATA_FORMAT:
                raise ModelFileError(f"{where}: metadata format {props['coldpick_format']}, this runtime reads "
                                     f"{METADATA_FORMAT}")
            meta = cls(
                names=names,
                stride=stride,
                imgsz_hw=_parse_int_list(props.get("imgsz"), 2, "imgsz", where),
                letterbox_color=_parse_int_list(props.get("letterbox_color", "[114, 114, 114]"), 3,
                                                "letterbox_color", where),
                output_layout=props.get("output_layout", OUTPUT_LAYOUT),
                variant=props.get("variant", "unknown"),
                scale=props.get("scale", "unknown"),
                dataset=props.get("dataset", "unknown"),
                source_sha256=props.get("source_sha256", ""),
                coldpick_version=props.get("coldpick_version", ""),
                precision=props.get("precision", "fp32"),
                boxes=props.get("boxes", "carton"),
                dynamic=dynamic,
                extra={k: v for k, v in props.items() if k not in known},
            )
        meta._check_graph(in_shape, out_shape, where)
        return meta

    def _check_graph(self, in_shape, out_shape, where) -> None:
        if self.boxes not in BOX_KINDS:
            raise ModelFileError(f"{where}: metadata boxes {self.boxes!r}, expected one of {', '.join(BOX_KINDS)}")
        if self.output_layout != OUTPUT_LAYOUT:
            raise ModelFileError(f"{where}: output layout {self.output_layout!r}, this runtime decodes {OUTPUT_LAYOUT!r}")
        if isinstance(out_shape[2], int) and out_shape[2] != 5 + self.nc:
            raise ModelFileError(f"{where}: output has {out_shape[2]} values per box but metadata names "
                                 f"{self.nc} classes (expected {5 + self.nc})")
        if not self.dynamic and tuple(in_shape[2:]) != self.imgsz_hw:
            raise ModelFileError(f"{where}: metadata imgsz {list(self.imgsz_hw)} but the graph input is "
                                 f"{list(in_shape[2:])}")
        if any(s % self.stride for s in self.imgsz_hw):
            raise ModelFileError(f"{where}: imgsz {list(self.imgsz_hw)} is not a multiple of stride {self.stride}")


def _parse_names(text: str | None, out_shape, where) -> tuple[str, ...]:
    if text is None:
        if not isinstance(out_shape[2], int):
            raise ModelFileError(f"{where}: no class names in metadata and the output shape is dynamic")
        log.warning("%s: no class names in metadata; calling them class0..", where)
        return tuple(f"class{i}" for i in range(out_shape[2] - 5))
    try:
        value = ast.literal_eval(text)  # yolov5 writes str(dict); literals only, never eval
    except (ValueError, SyntaxError) as exc:
        raise ModelFileError(f"{where}: metadata 'names' is not a list or dict literal ({exc})") from None
    if isinstance(value, dict) and sorted(value) == list(range(len(value))):
        return tuple(str(value[i]) for i in range(len(value)))
    if isinstance(value, (list, tuple)) and value:
        return tuple(str(v) for v in value)
    raise ModelFileError(f"{where}: metadata 'names' must map 0..nc-1 to names, got {text[:80]!r}")


def _parse_int(text: str, key: str, where) -> int:
    try:
        value = int(ast.literal_eval(text))
    except (ValueError, SyntaxError, TypeError):
        raise ModelFileError(f"{where}: metadata {key!r} is not an integer: {text[:40]!r}") from None
    if value < 1:
        raise ModelFileError(f"{where}: metadata {key!r} must be >= 1, got {value}")
    return value


def _parse_int_list(text: str | None, n: int, key: str, where) -> tuple[int, ...]:
    try:
        value = json.loads(text) if text is not None else None
        if isinstance(value, int):
            value = [value] * n
        out = tuple(int(v) for v in value)
    except (ValueError, TypeError):
        raise ModelFileError(f"{where}: metadata {key!r} is not a list of {n} integers: {str(text)[:40]!r}") from None
    if len(out) != n:
        raise ModelFileError(f"{where}: metadata {key!r} has {len(out)} values, expected {n}")
    return out


def _open_session(path: str | Path, so: ort.SessionOptions) -> ort.InferenceSession:
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    try:
        return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    except _ORT_ERRORS as exc:
        first = (str(exc).strip().splitlines() or ["?"])[0][:200]
        raise ModelFileError(f"{path}: ONNX Runtime cannot load it as a model ({first})") from None


@dataclass(frozen=True)
class DetectTiming:
    """Milliseconds per stage of one detect() call (time.monotonic), and whether NMS cut anything."""

    letterbox_ms: float
    infer_ms: float
    nms_ms: float
    candidates: int  # boxes above the thresholds before NMS
    truncated: bool  # NMS hit max_nms or max_det on this frame


class Detector:
    """One ONNX Runtime session on the CPU, a preallocated input, and yolov5 pre/post-processing."""

    def __init__(self, path: str | Path, threads: int = 2):
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # The pool's worker spins within a run (each op's start stays cheap) but blocks once run() returns:
        # left spinning, it holds the second core through the frame's letterbox, locate and link write,
        # where cv2's own thread and the MCU link's wake-ups need it (issue 9: letterbox 0.64 -> 0.43 ms,
        # the link write 0.16-0.36 -> 0.07 ms; docs/notes/2026-12-22/probes/spin_between_runs.py).
        so.add_session_config_entry("session.force_spinning_stop", "1")
        self.path = Path(path)
        self.session = _open_session(self.path, so)
        self.meta = ModelMeta.from_session(self.session, self.path)
        self.input_name = self.session.get_inputs()[0].name
        self.threads = threads
        self.nms_stats = NmsStats()
        self._writer = BlobWriter(self.meta.imgsz_hw, self.meta.letterbox_color)  # letterbox + blob, preallocated
        log.info("detector %s: %s-%s %s, input %dx%d (HxW), %d classes, %d threads%s", self.path.name,
                 self.meta.variant, self.meta.scale, self.meta.precision, *self.meta.imgsz_hw, self.meta.nc,
                 threads, " (bare yolov5 metadata)" if self.meta.bare else "")

    @property
    def input_blob(self) -> np.ndarray:
        """The (1, 3, H, W) float32 input the last detect() letterboxed its image into (what it ran)."""
        return self._writer.blob

    def infer(self, blob: np.ndarray) -> np.ndarray:
        """(1, 3, H, W) float32 -> raw (1, N, 5+nc)."""
        return self.session.run(None, {self.input_name: blob})[0]

    def resized_hw(self, src_hw: tuple[int, int]) -> tuple[int, int]:
        """The (H, W) the letterbox resizes an image of src_hw to (what detect(..., source_hw) takes)."""
        return self._writer.resized_hw(src_hw)

    def detect(
        self, img_bgr: np.ndarray, conf_thres: float = 0.25, iou_thres: float = 0.45, max_det: int = 300,
        source_hw: tuple[int, int] | None = None,
    ) -> tuple[np.ndarray, DetectTiming]:
        """HxWx3 uint8 BGR -> (M, 6) float32 x1, y1, x2, y2 (image px), conf, cls, and the stage timings.

        source_hw: img_bgr is an image of that size already resized to resized_hw(source_hw); the boxes
        come back in the source's pixels.
        """
        t0 = time.monotonic()
        lb = self._writer(img_bgr, source_hw)
        t1 = time.monotonic()
        raw = self.infer(self._writer.blob)
        t2 = time.monotonic()
        truncated_before = self.nms_stats.truncated
        candidates_before = self.nms_stats.candidates
        dets = non_max_suppression(raw, conf_thres, iou_thres, max_det=max_det, stats=self.nms_stats)[0]
        dets = lb.boxes_to_source(dets)
        t3 = time.monotonic()
        timing = DetectTiming(
            (t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3,
            self.nms_stats.candidates - candidates_before, self.nms_stats.truncated > truncated_before,
        )
        return dets, timing

    def warmup(self, runs: int = 1) -> None:
        """Run the session on a grey input so the first real frame does not pay for allocation."""
        blob = np.full((1, 3, *self.meta.imgsz_hw), self.meta.letterbox_color[0] / 255, dtype=np.float32)
        for _ in range(runs):
            self.infer(blob)
