"""The contact sheet: rendered scenes with their truth drawn, to judge the renderer by eye.

Row 1 is one scene as the rig sees it: left eye, right eye, and the left depth map (near = warm).
The other tiles are left-eye frames of further seeds under varied cold-store conditions. Green boxes are
labelled cartons, thin red boxes are ignore-flagged (mostly hidden) ones, dots are front-face centres.
"""

from __future__ import annotations

import cv2
import numpy as np

from sim.effects import Conditions
from sim.rig import StereoRig
from sim.scene import SceneConfig
from sim.stereo import StereoSample, synthesize

TILE = (640, 360)
CONDITION_CYCLE = ("clear", "cold", None, "harsh", None, "cold")  # None = randomly sampled


def draw_truth(image: np.ndarray, sample: StereoSample, eye: str = "left", scale: float = 1.0) -> np.ndarray:
    """The image with truth boxes and face centres drawn (a copy)."""
    out = image.copy()
    for t in sample.truth:
        e = t.eye(eye)
        if e.visible_px == 0:
            continue
        x1, y1, x2, y2 = (e.xyxy_px * scale).round().astype(int)
        if e.ignore:
            cv2.rectangle(out, (x1, y1), (x2, y2), (40, 40, 230), 1, cv2.LINE_AA)
            continue
        cv2.rectangle(out, (x1, y1), (x2, y2), (60, 230, 60), 2, cv2.LINE_AA)
        cx, cy = (e.face_centre_px * scale).round().astype(int)
        cv2.circle(out, (cx, cy), 3, (0, 255, 255), -1, cv2.LINE_AA)
    return out


def depth_tile(depth_m: np.ndarray, max_m: float = 6.0) -> np.ndarray:
    """A colour-mapped depth image (H, W, 3) uint8, near = warm."""
    d = np.where(np.isfinite(depth_m), depth_m, max_m)
    scaled = np.clip(255.0 * (1.0 - d / max_m), 0, 255).astype(np.uint8)
    return cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)


def _caption(tile: np.ndarray, text: str) -> np.ndarray:
    cv2.rectangle(tile, (0, 0), (tile.shape[1], 22), (0, 0, 0), -1)
    cv2.putText(tile, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def _describe(sample: StereoSample) -> str:
    c = sample.conditions
    n_lab = sum(not t.left.ignore for t in sample.truth)
    n_ign = sum(t.left.ignore and t.left.visible_px > 0 for t in sample.truth)
    return (f"seed {sample.seed} {sample.render.scene.kind}: {n_lab} cartons (+{n_ign} ignored) | "
            f"haze {c.haze_per_m:.2f}/m exp {c.exposure:.2f} glare {c.glare:.1f} cond {c.condensation:.1f} "
            f"blur {c.motion_blur_px:.0f}px")


def contact_sheet(rig: StereoRig, seed: int = 0, tiles: int = 9, columns: int = 3,
                  config: SceneConfig | None = None) -> np.ndarray:
    """The sheet (H, W, 3) uint8: a stereo + depth row, then `tiles` annotated left frames."""
    scale = TILE[0] / rig.width
    size = (TILE[0], int(round(rig.height * scale)))
    first = synthesize(rig, seed, config, Conditions.preset("cold"))
    row1 = [
        _caption(cv2.resize(draw_truth(first.left, first, "left"), size, interpolation=cv2.INTER_AREA), "left: " + _describe(first)),
        _caption(cv2.resize(draw_truth(first.right, first, "right"), size, interpolation=cv2.INTER_AREA), "right eye"),
        _caption(cv2.resize(depth_tile(first.render.left.depth_m), size, interpolation=cv2.INTER_NEAREST),
                 "left depth (0-6 m)"),
    ]
    rows = [np.hstack(row1[:columns] + [np.zeros_like(row1[0])] * max(0, columns - 3))]
    row: list[np.ndarray] = []
    for i in range(tiles):
        preset = CONDITION_CYCLE[i % len(CONDITION_CYCLE)]
        conditions = Conditions.preset(preset) if preset else None
        sample = synthesize(rig, seed + 1 + i, config, conditions, eyes=("left",))
        tile = cv2.resize(draw_truth(sample.left, sample), size, interpolation=cv2.INTER_AREA)
        row.append(_caption(tile, f"[{preset or 'random'}] " + _describe(sample)))
        if len(row) == columns:
            rows.append(np.hstack(row))
            row = []
    if row:
        rows.append(np.hstack(row + [np.zeros_like(row[0])] * (columns - len(row))))
    return np.vstack(rows)
