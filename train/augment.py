"""Training augmentation after yolov5: mosaic, random affine (scale, translate), HSV jitter and left-right flip.

All functions take an explicit numpy Generator, so a sample is a pure function of (seed, epoch, index) and
training is reproducible with any number of loader workers. Boxes are (N, 5) `cls x1 y1 x2 y2` in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from train.dataset import ImageSet, labels_to_px

PAD_COLOR = (114, 114, 114)  # yolov5's letterbox grey; the exported model records the same colour


@dataclass(frozen=True)
class AugmentConfig:
    """yolov5's hyp.scratch-low augmentation values; the docs say which ones this project changed."""

    mosaic: float = 1.0  # probability of a 4-image mosaic
    hsv_h: float = 0.015  # hue gain (fraction)
    hsv_s: float = 0.7  # saturation gain
    hsv_v: float = 0.4  # value gain
    translate: float = 0.1  # fraction of the output size
    scale: float = 0.5  # zoom in 1 ± scale
    degrees: float = 0.0
    fliplr: float = 0.5


def xywhn_to_xyxy(labels: np.ndarray, w: float, h: float, padw: float = 0, padh: float = 0) -> np.ndarray:
    """(N, 5) `cls cx cy w h` normalised -> (N, 5) `cls x1 y1 x2 y2` pixels, shifted by the pad."""
    out = labels_to_px(labels, w, h).astype(labels.dtype)
    out[:, [1, 3]] += padw
    out[:, [2, 4]] += padh
    return out


def xyxy_to_xywhn(labels: np.ndarray, w: float, h: float) -> np.ndarray:
    """(N, 5) `cls x1 y1 x2 y2` pixels -> (N, 5) `cls cx cy w h` normalised."""
    out = labels.copy()
    out[:, 1] = (labels[:, 1] + labels[:, 3]) / 2 / w
    out[:, 2] = (labels[:, 2] + labels[:, 4]) / 2 / h
    out[:, 3] = (labels[:, 3] - labels[:, 1]) / w
    out[:, 4] = (labels[:, 4] - labels[:, 2]) / h
    return out


def box_candidates(before: np.ndarray, after: np.ndarray, wh_thr=2, ar_thr=20, area_thr=0.1) -> np.ndarray:
    """Keep boxes (4, N xyxy) that stay > 2 px, keep > 10% of their scaled area and are not slivers (yolov5)."""
    w1, h1 = before[2] - before[0], before[3] - before[1]
    w2, h2 = after[2] - after[0], after[3] - after[1]
    ar = np.maximum(w2 / (h2 + 1e-16), h2 / (w2 + 1e-16))
    return (w2 > wh_thr) & (h2 > wh_thr) & (w2 * h2 / (w1 * h1 + 1e-16) > area_thr) & (ar < ar_thr)


def random_affine(img, labels, out_hw, cfg: AugmentConfig, rng: np.random.Generator, center_hw=None):
    """Rotate/scale about the source centre, then place at a jittered spot of an out_hw canvas.

    center_hw: the source point that lands in the output centre before translation (default the image centre).
    Returns the warped image (out_h, out_w, 3) and the surviving boxes (N, 5) `cls x1 y1 x2 y2`.
    """
    oh, ow = out_hw
    cy, cx = center_hw if center_hw is not None else (img.shape[0] / 2, img.shape[1] / 2)
    C = np.eye(3)
    C[0, 2], C[1, 2] = -cx, -cy
    R = np.eye(3)
    angle = rng.uniform(-cfg.degrees, cfg.degrees)
    s = rng.uniform(1 - cfg.scale, 1 + cfg.scale)
    R[:2] = cv2.getRotationMatrix2D((0, 0), angle, s)
    T = np.eye(3)
    T[0, 2] = rng.uniform(0.5 - cfg.translate, 0.5 + cfg.translate) * ow
    T[1, 2] = rng.uniform(0.5 - cfg.translate, 0.5 + cfg.translate) * oh
    M = T @ R @ C
    out = cv2.warpAffine(img, M[:2], dsize=(ow, oh), borderValue=PAD_COLOR)
    n = len(labels)
    if n == 0:
        return out, labels.reshape(0, 5)
    corners = np.ones((n * 4, 3))
    corners[:, :2] = labels[:, [1, 2, 3, 4, 1, 4, 3, 2]].reshape(n * 4, 2)  # x1y1, x2y2, x1y2, x2y1
    xy = (corners @ M.T)[:, :2].reshape(n, 8)
    new = np.stack([xy[:, 0::2].min(1), xy[:, 1::2].min(1), xy[:, 0::2].max(1), xy[:, 1::2].max(1)], 1)
    new[:, [0, 2]] = new[:, [0, 2]].clip(0, ow)
    new[:, [1, 3]] = new[:, [1, 3]].clip(0, oh)
    keep = box_candidates(labels[:, 1:5].T * s, new.T)
    result = np.concatenate([labels[keep, :1], new[keep]], 1)
    return out, result


def mosaic4(data: ImageSet, index: int, shape_hw: tuple[int, int], rng: np.random.Generator):
    """yolov5's 4-image mosaic on a (2h, 2w) canvas around a random centre -> image, `cls x1 y1 x2 y2` boxes."""
    sh, sw = shape_hw
    yc, xc = int(rng.uniform(sh / 2, 3 * sh / 2)), int(rng.uniform(sw / 2, 3 * sw / 2))
    indices = [index, *rng.integers(0, len(data), 3).tolist()]
    H, W = 2 * sh, 2 * sw
    canvas = np.full((H, W, 3), PAD_COLOR[0], np.uint8)
    boxes = []
    for k, i in enumerate(indices):
        img = data.image(i)
        h, w = img.shape[:2]
        if k == 0:  # top left
            x1a, y1a, x2a, y2a = max(xc - w, 0), max(yc - h, 0), xc, yc
            x1b, y1b, x2b, y2b = w - (x2a - x1a), h - (y2a - y1a), w, h
        elif k == 1:  # top right
            x1a, y1a, x2a, y2a = xc, max(yc - h, 0), min(xc + w, W), yc
            x1b, y1b, x2b, y2b = 0, h - (y2a - y1a), min(w, x2a - x1a), h
        elif k == 2:  # bottom left
            x1a, y1a, x2a, y2a = max(xc - w, 0), yc, xc, min(H, yc + h)
            x1b, y1b, x2b, y2b = w - (x2a - x1a), 0, w, min(y2a - y1a, h)
        else:  # bottom right
            x1a, y1a, x2a, y2a = xc, yc, min(xc + w, W), min(H, yc + h)
            x1b, y1b, x2b, y2b = 0, 0, min(w, x2a - x1a), min(y2a - y1a, h)
        canvas[y1a:y2a, x1a:x2a] = img[y1b:y2b, x1b:x2b]
        lab = data.labels[i]
        if len(lab):
            xyxy = xywhn_to_xyxy(lab, w, h, x1a - x1b, y1a - y1b)
            # Clip to this tile's visible window: a box cut by the canvas edge shrinks with its image.
            xyxy[:, [1, 3]] = xyxy[:, [1, 3]].clip(x1a, x2a)
            xyxy[:, [2, 4]] = xyxy[:, [2, 4]].clip(y1a, y2a)
            boxes.append(xyxy)
    labels = np.concatenate(boxes, 0) if boxes else np.zeros((0, 5), np.float32)
    labels = labels[(labels[:, 3] - labels[:, 1] > 1) & (labels[:, 4] - labels[:, 2] > 1)]
    return canvas, labels


def augment_hsv(img: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator) -> None:
    """Random hue, saturation and value gains, in place, through lookup tables."""
    if not (cfg.hsv_h or cfg.hsv_s or cfg.hsv_v):
        return
    r = rng.uniform(-1, 1, 3) * [cfg.hsv_h, cfg.hsv_s, cfg.hsv_v] + 1
    hue, sat, val = cv2.split(cv2.cvtColor(img, cv2.COLOR_BGR2HSV))
    x = np.arange(0, 256, dtype=r.dtype)
    lut_hue = ((x * r[0]) % 180).astype(np.uint8)
    lut_sat = np.clip(x * r[1], 0, 255).astype(np.uint8)
    lut_val = np.clip(x * r[2], 0, 255).astype(np.uint8)
    hsv = cv2.merge((cv2.LUT(hue, lut_hue), cv2.LUT(sat, lut_sat), cv2.LUT(val, lut_val)))
    cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR, dst=img)


def letterbox_labels(img: np.ndarray, labels_n: np.ndarray, shape_hw: tuple[int, int]):
    """Centre an image (already resized to fit) on a grey (h, w) canvas -> image, `cls x1 y1 x2 y2` boxes."""
    h, w = img.shape[:2]
    sh, sw = shape_hw
    r = min(sh / h, sw / w, 1.0)
    if r < 1:  # the cache resizes to the long side; a narrower training canvas needs a further shrink
        img = cv2.resize(img, (round(w * r), round(h * r)), interpolation=cv2.INTER_AREA)
        h, w = img.shape[:2]
    top, left = (sh - h) // 2, (sw - w) // 2
    canvas = np.full((sh, sw, 3), PAD_COLOR[0], np.uint8)
    canvas[top:top + h, left:left + w] = img
    return canvas, xywhn_to_xyxy(labels_n, w, h, left, top)


def training_sample(data: ImageSet, index: int, shape_hw: tuple[int, int], cfg: AugmentConfig,
                    rng: np.random.Generator, mosaic: bool | None = None):
    """One augmented sample: (h, w, 3) BGR uint8 and (N, 5) `cls cx cy w h` labels normalised to (w, h)."""
    use_mosaic = rng.random() < cfg.mosaic if mosaic is None else mosaic
    if use_mosaic:
        canvas, labels = mosaic4(data, index, shape_hw, rng)
    else:
        canvas, labels = letterbox_labels(data.image(index), data.labels[index], shape_hw)
    img, labels = random_affine(canvas, labels, shape_hw, cfg, rng)
    augment_hsv(img, cfg, rng)
    sh, sw = shape_hw
    labels = xyxy_to_xywhn(labels, sw, sh)
    if rng.random() < cfg.fliplr:
        img = np.ascontiguousarray(img[:, ::-1])
        labels[:, 1] = 1 - labels[:, 1]
    return img, labels.astype(np.float32)
