"""Detection metrics in numpy: COCO-style mAP50 and mAP50-95 (101-point), and the operating-point counts.

The matching and the averaging follow pycocotools' COCOeval for bounding boxes (all areas): per image,
detections in descending score order each take the still-unmatched ground truth of the same class with the
highest IoU >= the threshold; per class, the precision envelope is sampled at 101 recall points; mAP is the
mean over classes that have ground truth. A test holds this to |ΔmAP| <= 0.002 against pycocotools.

Ignore regions are COCO's crowd boxes (`iscrowd=1`), e.g. the mostly hidden cartons a sim dataset leaves out
of its labels: a detection that matches no free ground truth but covers an ignore region (intersection over
the DETECTION's area >= the threshold, as pycocotools computes it for crowd) is neither a true nor a false
positive; an ignore region is never missed, and one region can absorb any number of detections.

The operating point (what a deployed detector does at its confidence threshold) gives precision, recall and
the false-negative and false-positive rates of Wei et al. 2023, Table 3, which divide both counts by the
number of ground-truth instances (68 FN / 1824 instances = 3.73%).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)  # COCO's 0.50:0.05:0.95
RECALL_POINTS = np.linspace(0.0, 1.0, 101)  # COCO's 101 recall thresholds


def _intersection(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 4) and (M, 4) xyxy boxes -> (N, M) intersection areas, (N,) and (M,) box areas."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return np.clip(iw, 0, None) * np.clip(ih, 0, None), area_a, area_b


def _safe_div(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


def box_iou_xyxy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix of (N, 4) and (M, 4) xyxy boxes -> (N, M), COCO's formula (no +1 on widths)."""
    inter, area_a, area_b = _intersection(a, b)
    return _safe_div(inter, area_a[:, None] + area_b[None, :] - inter)


def box_ioa_xyxy(det: np.ndarray, region: np.ndarray) -> np.ndarray:
    """Intersection over the detection's area, (N, 4) x (M, 4) -> (N, M): pycocotools' IoU for crowd boxes."""
    inter, area_det, _ = _intersection(det, region)
    return _safe_div(inter, np.broadcast_to(area_det[:, None], inter.shape))


def match_detections(det_xyxy: np.ndarray, gt_xyxy: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """COCO greedy matching of score-sorted detections to ground truth -> (D, T) bool, True = true positive."""
    return match_with_ignore(det_xyxy, gt_xyxy, np.zeros((0, 4)), thresholds)[0]


def match_with_ignore(det_xyxy: np.ndarray, gt_xyxy: np.ndarray, ignore_xyxy: np.ndarray,
                      thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """COCO matching with crowd regions -> (tp, ignored), each (D, T) bool; a detection is FP where both are False.

    As pycocotools' evaluateImg: a detection takes the best free ground truth with IoU >= the threshold; only
    when there is none does it fall on an ignore region (intersection over its own area >= the threshold).
    """
    d, g = len(det_xyxy), len(gt_xyxy)
    nt = len(thresholds)
    tp = np.zeros((d, nt), dtype=bool)
    thr = np.minimum(np.asarray(thresholds, dtype=np.float64), 1 - 1e-10)[:, None]  # (T, 1)
    if d and len(ignore_xyxy):
        ignored = box_ioa_xyxy(det_xyxy, ignore_xyxy).max(1)[:, None] >= thr.T  # (D, T), before the truth wins
    else:
        ignored = np.zeros((d, nt), dtype=bool)
    if d == 0 or g == 0:
        return tp, ignored
    ious = box_iou_xyxy(det_xyxy, gt_xyxy)
    taken = np.zeros((len(thresholds), g), dtype=bool)
    rows = np.arange(len(thresholds))
    for di in np.flatnonzero(ious.max(1) >= thr.min()):
        ok = ~taken & (ious[di][None, :] >= thr)  # (T, G) still free and good enough
        masked = np.where(ok, ious[di][None, :], -1.0)
        # pycocotools keeps the last of equal IoUs (it skips only strictly smaller ones).
        m = g - 1 - np.argmax(masked[:, ::-1], axis=1)
        hit = ok[rows, m]
        taken[rows[hit], m[hit]] = True
        tp[di] = hit
    return tp, ignored & ~tp


@dataclass
class ImageResult:
    """One image's detections (N, 6: x1, y1, x2, y2, conf, cls), ground truth and ignore regions (M, 5: cls, x1,
    y1, x2, y2), all in pixels."""

    dets: np.ndarray
    gts: np.ndarray
    ignore: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))


@dataclass
class Metrics:
    """Everything `coldpick eval --json` reports about accuracy."""

    images: int
    instances: int
    map50: float
    map50_95: float
    precision: float
    recall: float
    tp: int
    fp: int
    fn: int
    fn_rate: float
    fp_rate: float
    conf_thres: float
    ignored_boxes: int = 0  # ignore regions in the ground truth (never counted as instances or misses)
    ignored_detections: int = 0  # detections at conf_thres that fell on an ignore region (neither TP nor FP)
    ap50_per_class: list[float] = field(default_factory=list)
    ap50_95_per_class: list[float] = field(default_factory=list)
    # PR curve at IoU 0.5 for plotting: recall points and the interpolated precision of each class.
    pr_recall: list[float] = field(default_factory=list, repr=False)
    pr_precision: list[list[float]] = field(default_factory=list, repr=False)

    def summary(self) -> dict:
        """The JSON-able figures without the curve arrays."""
        out = asdict(self)
        out.pop("pr_recall")
        out.pop("pr_precision")
        return out


def _per_class_ap(scores, tps, ignored, n_gt) -> tuple[np.ndarray, np.ndarray]:
    """COCO accumulate() for one class: (T,) AP and the (T, 101) interpolated precision."""
    order = np.argsort(-scores, kind="mergesort")
    tps, ignored = tps[order], ignored[order]
    tp_cum = np.cumsum(tps, axis=0).astype(np.float64)
    fp_cum = np.cumsum(~tps & ~ignored, axis=0).astype(np.float64)  # an ignored detection adds to neither
    nt = tps.shape[1]
    ap = np.zeros(nt)
    q_all = np.zeros((nt, len(RECALL_POINTS)))
    for t in range(nt):
        rc = tp_cum[:, t] / n_gt
        pr = tp_cum[:, t] / (tp_cum[:, t] + fp_cum[:, t] + np.spacing(1))
        pr = np.maximum.accumulate(pr[::-1])[::-1]  # precision envelope
        inds = np.searchsorted(rc, RECALL_POINTS, side="left")
        q = np.zeros(len(RECALL_POINTS))
        valid = inds < len(pr)
        q[valid] = pr[inds[valid]]
        q_all[t] = q
        ap[t] = q.mean()
    return ap, q_all


def evaluate(results: list[ImageResult], nc: int, conf_thres: float = 0.25, max_det: int = 100) -> Metrics:
    """Metrics over a dataset: mAP from all detections (up to max_det per image), counts at conf_thres."""
    nt = len(IOU_THRESHOLDS)
    per_class_scores: list[list[np.ndarray]] = [[] for _ in range(nc)]
    per_class_tps: list[list[np.ndarray]] = [[] for _ in range(nc)]
    per_class_ign: list[list[np.ndarray]] = [[] for _ in range(nc)]
    n_gt = np.zeros(nc, dtype=np.int64)
    tp_op = fp_op = ign_op = n_ignore = 0
    for res in results:
        dets = np.asarray(res.dets, dtype=np.float64).reshape(-1, 6)
        gts = np.asarray(res.gts, dtype=np.float64).reshape(-1, 5)
        ignore = np.asarray(res.ignore, dtype=np.float64).reshape(-1, 5)
        n_ignore += len(ignore)
        for c in range(nc):
            g = gts[gts[:, 0] == c, 1:5]
            d = dets[dets[:, 5] == c]
            d = d[np.argsort(-d[:, 4], kind="mergesort")][:max_det]
            n_gt[c] += len(g)
            tp, ign = match_with_ignore(d[:, :4], g, ignore[ignore[:, 0] == c, 1:5], IOU_THRESHOLDS)
            per_class_scores[c].append(d[:, 4])
            per_class_tps[c].append(tp)
            per_class_ign[c].append(ign)
            # The operating point (what ships at this threshold) is a score prefix of d, and greedy matching
            # of a prefix is the prefix of the matching.
            op = d[:, 4] >= conf_thres
            tp_op += int(tp[op, 0].sum())
            ign_op += int(ign[op, 0].sum())
            fp_op += int((op & ~tp[:, 0] & ~ign[:, 0]).sum())
    ap = np.full((nc, nt), np.nan)
    pr_curves = []
    for c in range(nc):
        if n_gt[c] == 0:
            pr_curves.append([0.0] * len(RECALL_POINTS))
            continue
        scores = np.concatenate(per_class_scores[c]) if per_class_scores[c] else np.zeros(0)
        tps = np.concatenate(per_class_tps[c]) if per_class_tps[c] else np.zeros((0, nt), bool)
        ign = np.concatenate(per_class_ign[c]) if per_class_ign[c] else np.zeros((0, nt), bool)
        ap[c], q = _per_class_ap(scores, tps, ign, n_gt[c])
        pr_curves.append(q[0].tolist())
    has_gt = n_gt > 0
    total_gt = int(n_gt.sum())
    fn_op = total_gt - tp_op
    return Metrics(
        images=len(results),
        instances=total_gt,
        map50=float(np.mean(ap[has_gt, 0])) if has_gt.any() else 0.0,
        map50_95=float(np.mean(ap[has_gt])) if has_gt.any() else 0.0,
        precision=tp_op / (tp_op + fp_op) if tp_op + fp_op else 0.0,
        recall=tp_op / total_gt if total_gt else 0.0,
        tp=tp_op,
        fp=fp_op,
        fn=fn_op,
        fn_rate=fn_op / total_gt if total_gt else 0.0,
        fp_rate=fp_op / total_gt if total_gt else 0.0,
        conf_thres=conf_thres,
        ignored_boxes=n_ignore,
        ignored_detections=ign_op,
        ap50_per_class=[float(x) for x in np.nan_to_num(ap[:, 0], nan=-1.0)],
        ap50_95_per_class=[float(x) for x in np.nan_to_num(ap.mean(1), nan=-1.0)],
        pr_recall=RECALL_POINTS.tolist(),
        pr_precision=pr_curves,
    )
