"""Weights -> ONNX that an edge box can trust: fused, checked, parity-tested against PyTorch, self-describing.

    report = export_onnx("runs/best.pt", "model.onnx", imgsz=(416, 416))
    report.parity.max_box_px, report.parity.max_score   # measured ORT-vs-torch differences

Exporter choice: torch.onnx's TorchScript tracer (`dynamo=False`). With torch 2.13 the dynamo exporter cannot
emit opset 17 for this graph (it builds opset 18 and its down-conversion fails, keeping 18), takes ~10x longer,
and pulls onnxscript into the path; the tracer emits the requested opset, honours `dynamic_axes` directly and is
the path yolov5's own export uses. Its deprecation warning is logged, not shown.

Every step writes into a temporary file beside `out`; only a model that passed onnx.checker, the parity check
and (for INT8) the agreement bound is renamed to `out`. Any failure raises and leaves no file.
"""

from __future__ import annotations

import copy
import json
import logging
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from edge_runtime import __version__
from edge_runtime.detector import DEFAULT_COLOR, OUTPUT_LAYOUT, ModelMeta
from edge_runtime.letterbox import letterbox, to_blob
from export.calibration import carton_wall
from export.errors import ExportError, ParityError
from models.atomic_file import atomic_output
from models.blocks import fuse_batchnorm
from models.checkpoint import LoadedCheckpoint, load_checkpoint

log = logging.getLogger("coldpick.export")

# ORT (fused graph, float32) vs PyTorch (unfused, float32) on the same input. Float32 reassociation and the
# folded BatchNorm move outputs by ~1e-4 px on fresh weights and 5e-3 px on trained ones (all-n at 416, whose
# largest decoded boxes are ~1500 px wide); a wrong graph moves them by whole pixels / whole percent.
PARITY_BOX_PX = 5e-2  # max |delta| of x, y, w, h in input pixels
PARITY_SCORE = 1e-4  # max |delta| of objectness and class scores (0..1)
INPUT_NAME, OUTPUT_NAME = "images", "output0"  # yolov5's names


@dataclass(frozen=True)
class Parity:
    max_box_px: float
    max_score: float
    inputs: int  # how many fixed inputs were compared
    box_tol_px: float = PARITY_BOX_PX
    score_tol: float = PARITY_SCORE


@dataclass(frozen=True)
class ExportReport:
    out: Path
    variant: str
    scale: str
    imgsz_hw: tuple[int, int]
    opset: int
    dynamic: bool
    bare: bool
    parity: Parity
    size_bytes: int
    seconds: float
    int8: object | None = None  # export.int8.Int8Agreement when --int8


def _imgsz_hw(imgsz) -> tuple[int, int]:
    if isinstance(imgsz, int):
        return imgsz, imgsz
    if len(imgsz) == 1:
        return int(imgsz[0]), int(imgsz[0])
    if len(imgsz) == 2:
        return int(imgsz[0]), int(imgsz[1])
    raise ExportError(f"--imgsz takes one size or H W, got {list(imgsz)}")


def export_onnx(
    weights: str | Path,
    out: str | Path,
    imgsz: int | tuple[int, ...] | None = None,
    opset: int = 17,
    dynamic: bool = False,
    bare: bool = False,
    int8: bool = False,
    calib: str | None = None,
    calib_count: int | None = None,
    variant: str | None = None,
    nc: int | None = None,
) -> ExportReport:
    """Export a coldpick or yolov5 checkpoint to ONNX; see the module docstring for the guarantees."""
    t_start = time.monotonic()
    ck = load_checkpoint(weights, variant=variant, nc=nc)
    imgsz_hw = _imgsz_hw(imgsz) if imgsz is not None else ck.config.imgsz
    stride = int(max(ck.model.detect.strides))
    if any(s <= 0 or s % stride for s in imgsz_hw):
        raise ExportError(f"--imgsz {imgsz_hw[0]} {imgsz_hw[1]}: each side must be a positive multiple of the "
                          f"model's stride {stride}")
    if int8 and opset < 13:
        raise ExportError(f"--int8 needs --opset >= 13 for per-channel QDQ, got {opset}")
    if int8 and not calib:
        raise ExportError("--int8 needs --calib SOURCE (a folder of frames, a glob, or synthetic:N)")
    if int8 and bare:
        raise ExportError("--bare writes yolov5's plain FP32 layout; it cannot be combined with --int8")
    if opset < 11:
        raise ExportError(f"--opset {opset} is too old; use 11 or newer (17 recommended)")
    from torch.onnx import _constants as onnx_constants  # the exporter's own limit (23 in torch 2.13)

    newest = min(onnx_constants.ONNX_TORCHSCRIPT_EXPORTER_MAX_OPSET, onnx_constants.ONNX_MAX_OPSET)
    if opset > newest:
        raise ExportError(f"--opset {opset}: this torch exports at most opset {newest} (17 recommended)")
    out = Path(out)
    with _torch_threads(1):
        return _export(ck, weights, out, imgsz_hw, stride, opset, dynamic, bare, int8, calib, calib_count, t_start)


@contextmanager
def _torch_threads(n: int):
    # Export's torch work is small; on a shared 2-core box two OpenMP threads spin against the other
    # processes and run ~50x slower than one (measured: 2.2 s vs 0.04 s per n-scale forward at 160 px).
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _export(ck, weights, out, imgsz_hw, stride, opset, dynamic, bare, int8, calib, calib_count, t_start):
    reference = ck.model.eval()
    fused = copy.deepcopy(reference)
    folded = fuse_batchnorm(fused)
    log.info("export %s-%s (%s checkpoint %s), %d BatchNorms folded, input %dx%d (HxW), opset %d%s",
             ck.config.variant, ck.config.scale, ck.source, Path(weights).name, folded, imgsz_hw[0], imgsz_hw[1],
             opset, ", dynamic" if dynamic else "")
    with atomic_output(out) as tmp:
        _trace_to_onnx(fused, tmp, imgsz_hw, opset, dynamic)
        proto = onnx.load(str(tmp))
        _inline_shared_initializers(proto)
        _run_checker(proto, out)
        _write_metadata(proto, ck, imgsz_hw, stride, bare, precision="fp32")
        onnx.save(proto, str(tmp))
        parity = check_parity(reference, tmp, imgsz_hw, dynamic, stride)
        int8_report = None
        if int8:
            from export.int8 import quantize_int8

            int8_report = quantize_int8(tmp, calib, calib_count)
        if not bare:
            proto = onnx.load(str(tmp))
            _set_props(proto, _parity_props(parity, int8_report))
            onnx.save(proto, str(tmp))
        size = tmp.stat().st_size
    report = ExportReport(out, ck.config.variant, ck.config.scale, imgsz_hw, opset, dynamic, bare, parity, size,
                          time.monotonic() - t_start, int8_report)
    log.info("wrote %s (%.1f MB) parity box %.2e px score %.2e", out, size / 1e6, parity.max_box_px,
             parity.max_score)
    return report


def _trace_to_onnx(model: torch.nn.Module, path: Path, imgsz_hw, opset: int, dynamic: bool) -> None:
    dummy = torch.zeros(1, 3, *imgsz_hw)
    axes = {INPUT_NAME: {0: "batch", 2: "height", 3: "width"}, OUTPUT_NAME: {0: "batch", 1: "anchors"}}
    with warnings.catch_warnings(record=True) as caught, torch.no_grad():
        warnings.simplefilter("always")
        try:
            torch.onnx.export(
                model, (dummy,), str(path), dynamo=False, opset_version=opset, do_constant_folding=True,
                input_names=[INPUT_NAME], output_names=[OUTPUT_NAME], dynamic_axes=axes if dynamic else None,
            )
        except (RuntimeError, torch.onnx.errors.OnnxExporterError, ValueError) as exc:
            raise ExportError(f"torch.onnx.export failed at opset {opset}: {str(exc).splitlines()[0][:200]}") from exc
    for w in caught:
        log.debug("torch.onnx: %s", str(w.message).splitlines()[0])


def _inline_shared_initializers(proto: onnx.ModelProto) -> int:
    """Replace `Identity(initializer)` nodes with their own initializer copies; returns how many.

    The tracer deduplicates initializers with equal values (e.g. the all-zero biases of a freshly initialised
    model) and reads them back through Identity nodes; the quantizer needs each conv bias to be an initializer.
    """
    inits = {i.name: i for i in proto.graph.initializer}
    inlined = [n for n in proto.graph.node if n.op_type == "Identity" and n.input[0] in inits]
    for node in inlined:
        copy_ = onnx.TensorProto()
        copy_.CopyFrom(inits[node.input[0]])
        copy_.name = node.output[0]
        proto.graph.initializer.append(copy_)
        proto.graph.node.remove(node)
    return len(inlined)


def _run_checker(proto: onnx.ModelProto, out: Path) -> None:
    try:
        onnx.checker.check_model(proto, full_check=True)
    except (onnx.checker.ValidationError, onnx.shape_inference.InferenceError) as exc:
        raise ExportError(f"{out}: onnx.checker rejected the exported graph: {str(exc).splitlines()[0][:200]}") \
            from exc


def boxes_of(dataset_tag: str) -> str:
    """What the detector was trained to box, from its dataset tag: a coldpick sim dataset with front-face labels
    (sim.dataset, tags ending in `-front`) boxes front faces; any other data (a YOLO dataset brought along,
    SCD-style whole-carton labels, a yolov5 checkpoint) is taken to box whole cartons."""
    return "front-face" if str(dataset_tag).endswith("-front") else "carton"


def model_meta(ck: LoadedCheckpoint, imgsz_hw, stride: int, precision: str) -> ModelMeta:
    """The self-description written into the ONNX file."""
    return ModelMeta(
        names=tuple(ck.config.names), stride=stride, imgsz_hw=tuple(imgsz_hw), letterbox_color=DEFAULT_COLOR,
        output_layout=OUTPUT_LAYOUT, variant=ck.config.variant, scale=ck.config.scale, dataset=ck.config.data,
        source_sha256=ck.sha256, coldpick_version=__version__, precision=precision, boxes=boxes_of(ck.config.data),
        extra={
            "strides": json.dumps(list(ck.model.detect.strides)),
            "anchors_px": json.dumps([list(a) for a in ck.model.spec.anchors]),
            "box_loss": ck.model.spec.box_loss,
            "source_format": ck.source,
            "source_file": ck.path.name,
            "train_imgsz": json.dumps(list(ck.config.imgsz)),
            **({"training": training} if (training := _training_provenance(ck.extra)) else {}),
        },
    )


def _training_provenance(extra: dict) -> str:
    """The checkpoint's plain-data training record (epoch, validation metrics, date) as JSON, or ''."""
    keys = ("epoch", "metrics", "yolov5_epoch", "yolov5_date")
    record = {k: extra[k] for k in keys if extra.get(k) is not None}
    try:
        return json.dumps(record, sort_keys=True, default=float) if record else ""
    except (TypeError, ValueError):  # a metric that is not plain data: keep the rest of the metadata
        return json.dumps({k: v for k, v in record.items() if k != "metrics"}, sort_keys=True)


def _write_metadata(proto: onnx.ModelProto, ck: LoadedCheckpoint, imgsz_hw, stride: int, bare: bool,
                    precision: str) -> None:
    props = model_meta(ck, imgsz_hw, stride, precision).to_metadata_props()
    if bare:  # exactly what yolov5's export.py writes
        props = {"stride": props["stride"], "names": props["names"]}
    del proto.metadata_props[:]
    _set_props(proto, props)
    proto.producer_name, proto.producer_version = "coldpick", __version__


def _set_props(proto: onnx.ModelProto, props: dict[str, str]) -> None:
    existing = {p.key: p for p in proto.metadata_props}
    for key, value in props.items():
        if key in existing:
            existing[key].value = value
        else:
            entry = proto.metadata_props.add()
            entry.key, entry.value = key, value


def _parity_props(parity: Parity, int8_report) -> dict[str, str]:
    props = {
        "parity_max_box_px": f"{parity.max_box_px:.3e}",
        "parity_max_score": f"{parity.max_score:.3e}",
        "parity_tolerance": f"box {parity.box_tol_px} px, score {parity.score_tol}",
    }
    if int8_report is not None:
        props.update(int8_report.metadata_props())
    return props


def fixed_inputs(imgsz_hw, n_images: int = 2) -> list[np.ndarray]:
    """The parity inputs: a seeded uniform-noise blob and letterboxed drawn carton walls, (1, 3, H, W) float32."""
    rng = np.random.default_rng(0)
    blobs = [rng.random((1, 3, *imgsz_hw), dtype=np.float32)]
    for seed in range(n_images):
        padded, _ = letterbox(carton_wall(1000 + seed), imgsz_hw)
        blobs.append(to_blob(padded))
    return blobs


def session(path: Path, threads: int = 2) -> ort.InferenceSession:
    """An ORT CPU session configured like the edge runtime's Detector."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def check_parity(reference: torch.nn.Module, onnx_path: Path, imgsz_hw, dynamic: bool, stride: int) -> Parity:
    """Compare ORT with the unfused PyTorch model on fixed inputs; raise ParityError beyond the tolerance."""
    sess = session(onnx_path, threads=1)
    blobs = fixed_inputs(imgsz_hw)
    if dynamic:  # prove the dynamic axes work: a second, non-square size
        h, w = imgsz_hw
        blobs.append(np.random.default_rng(1).random((1, 3, h + stride, max(stride, w - stride)), dtype=np.float32))
    max_box = max_score = 0.0
    for blob in blobs:
        got = sess.run(None, {INPUT_NAME: blob})[0]
        with torch.no_grad():
            want = reference(torch.from_numpy(blob)).numpy()
        if got.shape != want.shape:
            raise ParityError(f"ONNX output shape {got.shape} differs from PyTorch's {want.shape}")
        diff = np.abs(got.astype(np.float64) - want)
        max_box = max(max_box, float(diff[..., :4].max()))
        max_score = max(max_score, float(diff[..., 4:].max()))
    parity = Parity(max_box, max_score, len(blobs))
    if not (max_box <= PARITY_BOX_PX and max_score <= PARITY_SCORE):  # also catches NaN
        raise ParityError(f"ONNX Runtime disagrees with PyTorch: max box error {max_box:.3g} px "
                          f"(tolerance {PARITY_BOX_PX}), max score error {max_score:.3g} (tolerance {PARITY_SCORE})")
    return parity
