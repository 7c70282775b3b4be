"""The rectify stage: raw stereo pair -> row-aligned pair, with maps built once from the calibration file.

After rectification a point on the left image's row v sits on the same row of the right image, shifted
left by its disparity; detection boxes and `*_px` coordinates everywhere downstream are in the LEFT
RECTIFIED image. When the calibration is exactly identity (no distortion, eyes already aligned, P = K, as
for the default synthetic rig, which renders ideal images), the maps would copy pixels unchanged, so the
stage passes the frames through without a copy: `identity` says so and costs nothing.

A real calibration (a ZED 2i's raw frames are distorted) makes the remap the loop's dearest stage after
inference: both 1280x720 eyes took 7.6 ms on the 2-vCPU box with the machine to itself, 15.7 ms in the loop.
So the loop rectifies only what it reads (`rectify_lazy`): the detector's input is rectified at its own scale
(the raw left eye resized to the letterbox's size, then remapped with maps made for that size: a quarter
of the pixels), and each eye at full resolution only where the locate stage reads it (`LazyEye.ensure`).

    rectifier = Rectifier(calibration)
    left_rect, right_rect = rectifier.rectify(frame.left, frame.right)   # (H, W, 3) uint8 each
    pair = rectifier.rectify_lazy(frame.left, frame.right, small_wh=(640, 360))
    pair.left_small                       # (360, 640, 3) the left eye rectified at the detector's scale
    pair.half                             # at half size (the detector's scale is 1:2): left_small, a lazy right
    pair.right.ensure(r0, r1, c0, c1)     # that region of the full-resolution right eye, remapped now
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from calib.calibfile import Calibration


class Rectifier:
    """Undistort-and-rectify maps for both eyes (fixed-point maps: the fastest cv2.remap path)."""

    def __init__(self, calibration: Calibration, interpolation: int = cv2.INTER_LINEAR):
        self.calibration = calibration
        self.interpolation = interpolation
        cal = calibration
        self.identity = _is_identity(cal.K1, cal.D1, cal.rect.R1, cal.rect.P1) and _is_identity(
            cal.K2, cal.D2, cal.rect.R2, cal.rect.P2)
        self._maps = None
        self._small_maps: dict[tuple[int, tuple[int, int], bool], tuple[np.ndarray, np.ndarray]] = {}
        if not self.identity:
            self._maps = [
                cv2.initUndistortRectifyMap(K, D, R, P, cal.image_size, cv2.CV_16SC2)
                for K, D, R, P in ((cal.K1, cal.D1, cal.rect.R1, cal.rect.P1), (cal.K2, cal.D2, cal.rect.R2, cal.rect.P2))
            ]

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw (H, W, 3) pair -> rectified (H, W, 3) pair; refuses images of the wrong size."""
        self._check_sizes(left, right)
        if self.identity:
            return left, right
        out = []
        for image, (m1, m2) in zip((left, right), self._maps):
            out.append(cv2.remap(image, m1, m2, self.interpolation, borderMode=cv2.BORDER_CONSTANT))
        return out[0], out[1]

    def rectify_lazy(self, left: np.ndarray, right: np.ndarray, small_wh: tuple[int, int] | None = None,
                     fill: int | None = None) -> "RectifiedPair":
        """The pair as the loop reads it: full-resolution eyes remapped on demand, and the left eye at small_wh.

        With an identity calibration the eyes are the raw images (nothing to remap) and left_small is None: the
        detector's letterbox resizes the full image as before. fill: what the pixels not yet remapped hold
        (None: whatever the buffer had; the tests set one, so that a read that skipped `ensure` shows).
        """
        self._check_sizes(left, right)
        if self.identity:
            return RectifiedPair(left, right)
        small = self.rectify_small(left, small_wh) if small_wh is not None else None
        w, h = self.calibration.image_size
        right_half = None
        if small is not None and tuple(small_wh) == (w // 2, h // 2) and w % 2 == 0 and h % 2 == 0:
            # The detector's scale is 1:2, the coarse search's commonest level: it reads the left eye there
            # and the right eye's strips, rectified at half size where it reads them.
            right_half = LazyEye(lambda: cv2.resize(right, (w // 2, h // 2), interpolation=cv2.INTER_LINEAR),
                                 self._maps_at((w // 2, h // 2), 1), self.interpolation, fill,
                                 shape=(h // 2, w // 2, right.shape[2]))
        return RectifiedPair(LazyEye(left, self._maps[0], self.interpolation, fill,
                                     view_maps=lambda wh: self._maps_at(wh, 0, from_full=True)),
                             LazyEye(right, self._maps[1], self.interpolation, fill,
                                     view_maps=lambda wh: self._maps_at(wh, 1, from_full=True)), small, right_half)

    def _check_sizes(self, left: np.ndarray, right: np.ndarray) -> None:
        for eye, image in (("left", left), ("right", right)):
            h, w = image.shape[:2]
            if (w, h) != self.calibration.image_size:
                self.calibration.check_image_size(w, h, what=f"{eye} camera images")

    def rectify_small(self, left: np.ndarray, small_wh: tuple[int, int]) -> np.ndarray:
        """The left eye rectified straight at small_wh (W, H): raw resized to that size as the letterbox resizes
        (INTER_LINEAR, as training and `coldpick eval` do; at 1:2 that is the 2x2 average), then remapped.

        What cv2.resize of the full rectified eye gives, up to the order of two filters (tests: within a grey
        level or two), for a quarter of the remap at 2:1.
        """
        small_wh = (int(small_wh[0]), int(small_wh[1]))
        raw_small = cv2.resize(left, small_wh, interpolation=cv2.INTER_LINEAR)
        maps = self._maps_at(small_wh, 0)
        return cv2.remap(raw_small, maps[0], maps[1], self.interpolation, borderMode=cv2.BORDER_CONSTANT)

    def _maps_at(self, small_wh: tuple[int, int], eye: int, from_full: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """One eye's maps (0 left, 1 right) to its rectified image at small_wh, from its raw image downscaled
        to small_wh (from_full: from the full-resolution raw image itself); made once per size.

        Pixel centres: a full-resolution x is (x + 0.5) * s - 0.5 at scale s, so K and P are scaled by s and
        shifted by (s - 1) / 2 (only P from_full: the source is then the full-size image); the distortion is in
        normalized coordinates and does not change.
        """
        key = (eye, small_wh, from_full)
        if key not in self._small_maps:
            cal = self.calibration
            w, h = cal.image_size
            sx, sy = small_wh[0] / w, small_wh[1] / h
            S = np.array([[sx, 0.0, (sx - 1) / 2], [0.0, sy, (sy - 1) / 2], [0.0, 0.0, 1.0]])
            K, D, R, P = (cal.K1, cal.D1, cal.rect.R1, cal.rect.P1) if eye == 0 else (cal.K2, cal.D2, cal.rect.R2,
                                                                                    cal.rect.P2)
            self._small_maps[key] = cv2.initUndistortRectifyMap(K if from_full else S @ K, D, R, S @ P[:, :3],
                                                                small_wh, cv2.CV_16SC2)
        return self._small_maps[key]

    def raw_to_rect_px(self, xy_raw_px: np.ndarray, eye: str = "left") -> np.ndarray:
        """Raw (distorted) pixels (N, 2) of one eye -> rectified pixels (N, 2); e.g. to map sim truth boxes."""
        cal = self.calibration
        K, D, R, P = ((cal.K1, cal.D1, cal.rect.R1, cal.rect.P1) if eye == "left"
                      else (cal.K2, cal.D2, cal.rect.R2, cal.rect.P2))
        pts = np.asarray(xy_raw_px, np.float64).reshape(-1, 1, 2)
        if len(pts) == 0:
            return np.zeros((0, 2))
        return cv2.undistortPoints(pts, K, D, R=R, P=P).reshape(-1, 2)


def _is_identity(K, D, R, P, tol: float = 1e-9) -> bool:
    return bool(not np.any(np.abs(D) > tol) and np.allclose(R, np.eye(3), atol=tol)
                and np.allclose(P[:, :3], K, atol=1e-7))


class LazyEye:
    """One eye's full-resolution rectified image, remapped region by region as it is read.

    `image` is the (H, W, 3) buffer; only what `ensure` (or `full`) has been asked for holds the
    rectified pixels, the rest is unset. A region inside one already done is not remapped again; regions
    that overlap are (the same pixels come out). `ensure` takes a lock; `whole` and `view` (the console's
    picture, on its own thread) remap into a new array and take none, so they never hold up the loop.
    """

    def __init__(self, raw: Any, maps: tuple[np.ndarray, np.ndarray], interpolation: int = cv2.INTER_LINEAR,
                 fill: int | None = None, shape: tuple[int, ...] | None = None,
                 view_maps: Any = None):
        self.raw = raw  # the raw image, or a callable making it on first use (then `shape` is the image's)
        # (W, H) -> maps from `raw` to the rectified image at that size (Rectifier._maps_at, from_full), for view()
        self._view_maps = view_maps
        self._m1, self._m2 = maps
        self.interpolation = interpolation
        shape = raw.shape if shape is None else tuple(shape)
        # fill: what unread pixels hold (tests spot a read that skipped ensure)
        self.image = np.empty(shape, np.uint8) if fill is None else np.full(shape, fill, np.uint8)
        self.shape, self.ndim = self.image.shape, self.image.ndim
        self._done: list[tuple[int, int, int, int]] = []  # regions remapped (r0, r1, c0, c1)
        self._rows_done = np.zeros(self.shape[0], bool)  # rows remapped whole
        self._lock = threading.Lock()
        self.remapped_px = 0  # pixels remapped so far (what rectifying only what is read saves)

    def ensure(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """Rows [r0, r1) x columns [c0, c1) (clipped to the image) rectified in `image`; returns `image`.

        Whole rows are remapped only where not yet done whole; a part of rows, unless whole rows or one
        region already done hold it.
        """
        h, w = self.shape[:2]
        r0, r1, c0, c1 = max(int(r0), 0), min(int(r1), h), max(int(c0), 0), min(int(c1), w)
        if r1 <= r0 or c1 <= c0:
            return self.image
        with self._lock:
            if self._rows_done[r0:r1].all() or any(a <= r0 and r1 <= b and c <= c0 and c1 <= d
                                                   for a, b, c, d in self._done):
                return self.image
            whole_rows = c0 == 0 and c1 == w
            if whole_rows:
                todo = np.flatnonzero(~self._rows_done[r0:r1])
                r0, r1 = r0 + int(todo[0]), r0 + int(todo[-1]) + 1
            cv2.remap(self._source(), self._m1[r0:r1, c0:c1], self._m2[r0:r1, c0:c1], self.interpolation,
                      dst=self.image[r0:r1, c0:c1], borderMode=cv2.BORDER_CONSTANT)
            # Marked only once written: whole() reads the marks without the lock (cv2.remap lets go of the GIL).
            if whole_rows:
                self._rows_done[r0:r1] = True
            else:
                self._done.append((r0, r1, c0, c1))
            self.remapped_px += (r1 - r0) * (c1 - c0)
        return self.image

    def full(self) -> np.ndarray:
        """The whole eye rectified in `image`; returns `image`."""
        return self.ensure(0, self.shape[0], 0, self.shape[1])

    def whole(self) -> np.ndarray:
        """The whole eye rectified into a new array, without taking the lock or touching `image`: for another
        thread (the console's encoder), which must not hold up the loop's reads."""
        if self._rows_done.all():
            return self.image
        with self._lock:
            raw = self._source()
        return cv2.remap(raw, self._m1, self._m2, self.interpolation, borderMode=cv2.BORDER_CONSTANT)

    def view(self, size_wh: tuple[int, int]) -> np.ndarray:
        """The whole eye rectified at size_wh (W, H), in a new array, without the lock or touching `image`: the
        console's picture. Remapped straight from the raw image at that size (one bilinear pass, as the
        INTER_LINEAR resize of the rectified eye is, for a fraction of the whole remap); once the eye is
        rectified whole, or without view maps, that resize of it."""
        size_wh = (int(size_wh[0]), int(size_wh[1]))
        if self._rows_done.all() or self._view_maps is None:
            return cv2.resize(self.whole(), size_wh, interpolation=cv2.INTER_LINEAR)
        m1, m2 = self._view_maps(size_wh)
        with self._lock:
            raw = self._source()
        return cv2.remap(raw, m1, m2, self.interpolation, borderMode=cv2.BORDER_CONSTANT)

    def _source(self) -> np.ndarray:
        """The raw image (made on first use when given as a callable; under the lock)."""
        if callable(self.raw):
            self.raw = self.raw()
        return self.raw


@dataclass
class RectifiedPair:
    """A rectified pair as the loop reads it: each eye an array (identity calibration) or a LazyEye, and
    the left eye at the detector's input scale when the eyes are lazy (None: letterbox the full left)."""

    left: np.ndarray | LazyEye
    right: np.ndarray | LazyEye
    left_small: np.ndarray | None = None
    right_half: LazyEye | None = None  # the right eye at half size, lazy; only when left_small is at half size

    @property
    def half(self) -> tuple[np.ndarray, LazyEye] | None:
        """(left, right) at exactly half size, for the coarse stereo search; None when there is no such pair."""
        return None if self.right_half is None else (self.left_small, self.right_half)


def eye_image(eye: np.ndarray | LazyEye, size_wh: tuple[int, int] | None = None) -> np.ndarray:
    """The whole rectified image of an eye (a LazyEye's, remapped into a new array: LazyEye.whole); at size_wh
    (W, H), its INTER_LINEAR resize (a LazyEye's straight from its raw image: LazyEye.view)."""
    if size_wh is None or (int(size_wh[0]), int(size_wh[1])) == (eye.shape[1], eye.shape[0]):
        return eye.whole() if isinstance(eye, LazyEye) else eye
    if isinstance(eye, LazyEye):
        return eye.view(size_wh)
    return cv2.resize(eye, (int(size_wh[0]), int(size_wh[1])), interpolation=cv2.INTER_LINEAR)
