"""Calibration (and parity) images for export: a folder of real frames, or carton walls drawn with OpenCV.

SOURCE forms:  `frames/` (every .png/.jpg/.jpeg/.bmp inside, sorted), `frames/*.png` (a glob),
`synthetic` or `synthetic:N` (N drawn stacks of cartons, deterministic; default N = 32).
"""

from __future__ import annotations

import glob
from pathlib import Path

import cv2
import numpy as np

from export.errors import ExportError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
DEFAULT_SYNTHETIC = 32


def calibration_images(source: str, limit: int | None = None) -> list[np.ndarray]:
    """Load or draw the calibration images named by SOURCE; HxWx3 uint8 BGR each."""
    if source == "synthetic" or source.startswith("synthetic:"):
        _, _, n = source.partition(":")
        try:
            count = int(n) if n else DEFAULT_SYNTHETIC
        except ValueError:
            raise ExportError(f"--calib {source!r}: expected synthetic:N with an integer N") from None
        if count < 1:
            raise ExportError(f"--calib {source!r}: N must be >= 1")
        return [carton_wall(seed) for seed in range(min(count, limit or count))]
    path = Path(source)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    else:
        files = sorted(Path(p) for p in glob.glob(source) if Path(p).suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ExportError(f"--calib {source!r}: no images found (a folder, a glob, or synthetic:N)")
    files = files[:limit] if limit else files
    images = []
    for f in files:
        img = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if img is None:
            raise ExportError(f"--calib: cannot read image {f}")
        images.append(img)
    return images


def carton_wall(seed: int, size_hw: tuple[int, int] = (720, 1280)) -> np.ndarray:
    """A stack of brown cartons with tape, labels, shading and sensor noise on a dark store background."""
    rng = np.random.default_rng(seed)
    h, w = size_hw
    img = np.full((h, w, 3), rng.integers(20, 70), np.uint8)
    img[int(h * rng.uniform(0.75, 0.9)):] = rng.integers(60, 110)  # floor
    cols, rows = int(rng.integers(3, 7)), int(rng.integers(3, 6))
    x0, x1 = int(w * rng.uniform(0.05, 0.2)), int(w * rng.uniform(0.8, 0.95))
    y0, y1 = int(h * rng.uniform(0.05, 0.2)), int(h * rng.uniform(0.75, 0.9))
    cw, ch = (x1 - x0) / cols, (y1 - y0) / rows
    for r in range(rows):
        for c in range(cols):
            if rng.random() < 0.1:
                continue  # a gap where a carton was picked
            jitter = rng.uniform(-0.04, 0.04, 4) * (cw, ch, cw, ch)
            a = (int(x0 + c * cw + 2 + jitter[0]), int(y0 + r * ch + 2 + jitter[1]))
            b = (int(x0 + (c + 1) * cw - 2 + jitter[2]), int(y0 + (r + 1) * ch - 2 + jitter[3]))
            brown = np.array([40, 90, 150]) * rng.uniform(0.6, 1.2) + rng.integers(-15, 15, 3)
            cv2.rectangle(img, a, b, tuple(int(v) for v in np.clip(brown, 0, 255)), -1)
            cv2.rectangle(img, a, b, (25, 45, 70), 2)
            mid = (a[0] + b[0]) // 2
            cv2.line(img, (mid, a[1]), (mid, b[1]), (120, 160, 190), max(2, int(cw * 0.06)))  # tape
            if rng.random() < 0.6:
                lx, ly = a[0] + int((b[0] - a[0]) * 0.6), a[1] + int((b[1] - a[1]) * 0.2)
                cv2.rectangle(img, (lx, ly), (lx + int(cw * 0.25), ly + int(ch * 0.2)), (235, 235, 235), -1)
    shade = np.linspace(rng.uniform(0.6, 1.0), rng.uniform(0.8, 1.2), w)[None, :, None]
    noisy = img * shade + rng.normal(0, rng.uniform(2, 8), img.shape)
    out = np.clip(noisy, 0, 255).astype(np.uint8)
    if rng.random() < 0.5:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.5, 1.5))
    return out
