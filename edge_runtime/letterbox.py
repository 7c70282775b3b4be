"""The letterbox stage: resize keeping the aspect ratio, pad to the model's input, and remember how to undo it.

    padded, lb = letterbox(left_rect, (416, 416), color=(114, 114, 114))
    blob = to_blob(padded)                      # (1, 3, H, W) float32 RGB in 0..1, what the ONNX model takes
    xyxy_px = lb.boxes_to_source(xyxy_input)    # boxes from model-input pixels back to left_rect pixels
    writer = BlobWriter((384, 640)); lb = writer(left_rect)   # both in one pass into writer.blob (the Detector)

Same geometry as yolov5's `letterbox` (centred padding, `round(dw -/+ 0.1)` split), but the record keeps the
per-axis scale that the integer resize actually applied, so the inverse is exact rather than approximate.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from edge_runtime import fastpath


@dataclass(frozen=True)
class Letterbox:
    """What letterbox() did: source (H, W), scale per axis, pad (left, top) in input pixels, output (H, W)."""

    src_shape_hw: tuple[int, int]
    shape_hw: tuple[int, int]
    gain_xy: tuple[float, float]  # input px per source px, along x and along y
    pad_xy: tuple[int, int]  # left and top border in input px

    @property
    def gain(self) -> float:
        """The nominal (yolov5) ratio: input px per source px."""
        return min(self.gain_xy)

    def boxes_to_source(self, xyxy: np.ndarray, clip: bool = True, fast: bool | None = None) -> np.ndarray:
        """(M, >=4) boxes x1, y1, x2, y2 in input px -> a float32 copy in source px (extra columns kept).

        The numpy steps below define it; the compiled kernel (fast=None: where it is built) runs the same
        float32 steps in one call, 0.1 ms less a frame than these eight small-array calls after inference.
        """
        out = np.array(xyxy, dtype=np.float32, copy=True).reshape(-1, np.shape(xyxy)[-1])
        kernels = fastpath.use(fast)
        if kernels is not None and out.shape[1] >= 4:
            kernels.to_source(out, *self.pad_xy, *self.gain_xy, self.src_shape_hw[1], self.src_shape_hw[0], clip)
            return out
        xs, ys = out[:, 0:4:2], out[:, 1:4:2]  # views, in place: this runs on every frame, after inference
        xs -= self.pad_xy[0]
        xs /= self.gain_xy[0]
        ys -= self.pad_xy[1]
        ys /= self.gain_xy[1]
        if clip:
            h, w = self.src_shape_hw
            np.clip(xs, 0, w, out=xs)
            np.clip(ys, 0, h, out=ys)
        return out

    def boxes_to_input(self, xyxy: np.ndarray) -> np.ndarray:
        """The forward map: (M, >=4) source px boxes -> input px (for drawing or for labels)."""
        out = np.array(xyxy, dtype=np.float32, copy=True).reshape(-1, np.shape(xyxy)[-1])
        out[:, [0, 2]] = out[:, [0, 2]] * self.gain_xy[0] + self.pad_xy[0]
        out[:, [1, 3]] = out[:, [1, 3]] * self.gain_xy[1] + self.pad_xy[1]
        return out


def _geometry(src_hw: tuple[int, int], new_shape_hw: tuple[int, int], stride: int, auto: bool,
              scaleup: bool) -> tuple[tuple[int, int], tuple[int, int, int, int]]:
    """The resized (W, H) and the (top, bottom, left, right) borders letterbox() uses, as yolov5 splits them."""
    h0, w0 = src_hw
    r = min(new_shape_hw[0] / h0, new_shape_hw[1] / w0)
    if not scaleup:
        r = min(r, 1.0)
    new_w, new_h = int(round(w0 * r)), int(round(h0 * r))
    dw, dh = new_shape_hw[1] - new_w, new_shape_hw[0] - new_h
    if auto:
        dw, dh = dw % stride, dh % stride
    dw, dh = dw / 2, dh / 2
    return (new_w, new_h), (int(round(dh - 0.1)), int(round(dh + 0.1)), int(round(dw - 0.1)), int(round(dw + 0.1)))


def letterbox(
    img_bgr: np.ndarray,
    new_shape_hw: tuple[int, int] | int,
    color: tuple[int, int, int] = (114, 114, 114),
    stride: int = 32,
    auto: bool = False,
    scaleup: bool = True,
) -> tuple[np.ndarray, Letterbox]:
    """HxWx3 uint8 -> (padded image, Letterbox). auto=True pads only to a multiple of `stride` (dynamic models)."""
    if img_bgr.ndim != 3 or img_bgr.shape[2] != 3:
        raise ValueError(f"letterbox expects an HxWx3 image, got shape {img_bgr.shape}")
    if isinstance(new_shape_hw, int):
        new_shape_hw = (new_shape_hw, new_shape_hw)
    h0, w0 = img_bgr.shape[:2]
    (new_w, new_h), (top, bottom, left, right) = _geometry((h0, w0), new_shape_hw, stride, auto, scaleup)
    resized = img_bgr if (w0, h0) == (new_w, new_h) else cv2.resize(img_bgr, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    padded = cv2.copyMakeBorder(resized, top, bottom, left, right, cv2.BORDER_CONSTANT, value=tuple(int(c) for c in color))
    record = Letterbox((h0, w0), padded.shape[:2], (new_w / w0, new_h / h0), (left, top))
    return padded, record


class BlobWriter:
    """letterbox() then to_blob() in one pass into a preallocated (1, 3, H, W) input: what the Detector runs.

    The padding is written once per source size, and each frame only resizes into a kept buffer (cv2.resize)
    and writes its channels into the blob's image part, scaled to 0..1: by the compiled kernel in one pass
    (edge_runtime.fastpath; fast=None takes it where it is built), or by the reference, cv2.split into kept
    planes and a multiply per plane (0.56 against 0.89 ms a 1280x720 frame for the two-step path). Both give
    the two-step path's values exactly (tests/edge_runtime/test_letterbox.py).
    """

    def __init__(self, shape_hw: tuple[int, int], color: tuple[int, int, int] = (114, 114, 114),
                 fast: bool | None = None):
        self._kernels = fastpath.use(fast)
        self.shape_hw = (int(shape_hw[0]), int(shape_hw[1]))
        self.color = tuple(int(c) for c in color)
        self.blob = np.zeros((1, 3, *self.shape_hw), dtype=np.float32)
        self._src_hw: tuple[int, int] | None = None
        self._resized: np.ndarray | None = None
        self._record: Letterbox | None = None

    def resized_hw(self, src_hw: tuple[int, int]) -> tuple[int, int]:
        """The (H, W) an image of src_hw is resized to before the padding."""
        (new_w, new_h), _ = _geometry(tuple(src_hw), self.shape_hw, 32, False, True)
        return new_h, new_w

    def __call__(self, img_bgr: np.ndarray, source_hw: tuple[int, int] | None = None) -> Letterbox:
        """Write one HxWx3 uint8 BGR image into self.blob; returns the Letterbox to map boxes back.

        source_hw: img_bgr is already resized (resized_hw(source_hw)) from an image of that size, and the
        boxes map back to that image (the loop's left eye rectified at the detector's scale).
        """
        if img_bgr.ndim != 3 or img_bgr.shape[2] != 3:
            raise ValueError(f"letterbox expects an HxWx3 image, got shape {img_bgr.shape}")
        src_hw = tuple(img_bgr.shape[:2]) if source_hw is None else (int(source_hw[0]), int(source_hw[1]))
        if src_hw != self._src_hw:
            self._layout(src_hw)
        lb = self._record
        (top, left), (h, w) = (lb.pad_xy[1], lb.pad_xy[0]), self._resized.shape[:2]
        if source_hw is not None and img_bgr.shape[:2] != (h, w):
            raise ValueError(f"letterbox: a pre-resized image of a {src_hw[1]}x{src_hw[0]} source must be "
                             f"{w}x{h}, got {img_bgr.shape[1]}x{img_bgr.shape[0]}")
        if (h, w) == img_bgr.shape[:2]:
            src = img_bgr
        else:
            cv2.resize(img_bgr, (w, h), dst=self._resized, interpolation=cv2.INTER_LINEAR)
            src = self._resized
        if self._kernels is not None and src.dtype == np.uint8 and src.strides[1:] == (3, 1):
            self._kernels.planes(src, self.blob, top, left)
            return lb
        # Into kept planes: cv2.split allocating three 230 KB planes a frame (fresh buffers that size come
        # from mmap, page faults and all) took 1.6 against 0.5 ms for the whole call (one-off A/B, idle box).
        cv2.split(src, self._planes)
        for c, plane in enumerate(self._planes[::-1]):  # BGR -> RGB
            np.multiply(plane, np.float32(1 / 255), out=self.blob[0, c, top:top + h, left:left + w], dtype=np.float32)
        return lb

    def _layout(self, src_hw: tuple[int, int]) -> None:
        (new_w, new_h), (top, _bottom, left, _right) = _geometry(src_hw, self.shape_hw, 32, False, True)
        for c, value in enumerate(self.color[::-1]):  # the border, RGB planes, as to_blob scales it
            self.blob[0, c] = np.float32(value) * np.float32(1 / 255)
        self._resized = np.empty((new_h, new_w, 3), np.uint8)
        self._planes = [np.empty((new_h, new_w), np.uint8) for _ in range(3)]
        self._record = Letterbox(tuple(src_hw), self.shape_hw, (new_w / src_hw[1], new_h / src_hw[0]), (left, top))
        self._src_hw = tuple(src_hw)


def to_blob(img_bgr: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """HxWx3 uint8 BGR -> (1, 3, H, W) float32 RGB in 0..1, written into `out` when given (no allocation)."""
    h, w = img_bgr.shape[:2]
    if out is None:
        out = np.empty((1, 3, h, w), dtype=np.float32)
    elif out.shape != (1, 3, h, w) or out.dtype != np.float32:
        raise ValueError(f"blob buffer is {out.shape} {out.dtype}, need (1, 3, {h}, {w}) float32")
    chw_rgb = img_bgr.transpose(2, 0, 1)[::-1]  # (3, H, W) view, channels reversed BGR -> RGB
    np.multiply(chw_rgb, np.float32(1 / 255), out=out[0], dtype=np.float32)
    return out
