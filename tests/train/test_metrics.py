"""train.metrics agrees with pycocotools on the same predictions (plain and with iscrowd=1 ignore regions),
and counts the operating point right."""

import contextlib
import io

import numpy as np
import pytest
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from train.metrics import ImageResult, box_iou_xyxy, evaluate, match_detections


def _random_set(rng, n_images, nc):
    results = []
    for _ in range(n_images):
        n_gt = rng.integers(0, 12)
        xy = rng.uniform(0, 500, (n_gt, 2))
        wh = rng.uniform(10, 120, (n_gt, 2))
        gts = np.column_stack([rng.integers(0, nc, n_gt), xy, xy + wh])
        dets = []
        for g in gts:  # jittered copies of the truth, some missed, some doubled
            for _ in range(rng.choice([0, 1, 1, 1, 2])):
                jitter = rng.normal(0, 0.08, 4) * np.r_[g[3] - g[1], g[4] - g[2], g[3] - g[1], g[4] - g[2]]
                box = g[1:5] + jitter
                box[2:] = np.maximum(box[2:], box[:2] + 1)
                cls = g[0] if rng.random() > 0.05 else rng.integers(0, nc)
                dets.append([*box, rng.random(), cls])
        for _ in range(rng.integers(0, 5)):  # background false positives
            xy0 = rng.uniform(0, 500, 2)
            dets.append([*xy0, *(xy0 + rng.uniform(10, 80, 2)), rng.random() * 0.7, rng.integers(0, nc)])
        results.append(ImageResult(np.array(dets, dtype=float).reshape(-1, 6), gts.reshape(-1, 5)))
    return results


def _box(rng, lo=10, hi=120):
    xy = rng.uniform(0, 500, 2)
    return np.r_[xy, xy + rng.uniform(lo, hi, 2)]


def _jitter(rng, box, sigma):
    w, h = box[2] - box[0], box[3] - box[1]
    out = box + rng.normal(0, sigma, 4) * np.r_[w, h, w, h]
    out[2:] = np.maximum(out[2:], out[:2] + 1)
    return out


def _inside(rng, box):
    """A sub-box of `box`: IoU with it is small, but its intersection over its own area is 1."""
    w, h = box[2] - box[0], box[3] - box[1]
    x1, y1 = box[0] + rng.uniform(0, 0.6) * w, box[1] + rng.uniform(0, 0.6) * h
    return np.r_[x1, y1, x1 + rng.uniform(0.1, 0.4) * w + 1, y1 + rng.uniform(0.1, 0.4) * h + 1]


def _crowd_set(rng, n_images, nc):
    """Random images with truth, ignore regions and detections built to hit the crowd rules' corners."""
    results = []
    for _ in range(n_images):
        gts = [[rng.integers(0, nc), *_box(rng)] for _ in range(rng.integers(0, 10))]
        crowd = [[rng.integers(0, nc), *_box(rng, 20, 200)] for _ in range(rng.integers(0, 5))]
        for g in gts[: rng.integers(0, 3)]:  # crowd regions overlapping normal truth of the same class
            crowd.append([g[0], *_jitter(rng, np.array(g[1:5]), 0.3)])
        dets = []
        for g in gts:  # found, missed or doubled; the doubles may fall on an overlapping crowd region
            for _ in range(rng.choice([0, 1, 1, 2])):
                cls = g[0] if rng.random() > 0.05 else rng.integers(0, nc)
                dets.append([*_jitter(rng, np.array(g[1:5]), 0.08), rng.random(), cls])
        for c in crowd:  # detections on ignore regions: copies, pieces inside, several on one region
            for _ in range(rng.choice([0, 1, 2, 3])):
                box = _jitter(rng, np.array(c[1:5]), 0.1) if rng.random() < 0.5 else _inside(rng, np.array(c[1:5]))
                dets.append([*box, rng.random(), c[0] if rng.random() > 0.1 else rng.integers(0, nc)])
        for _ in range(rng.integers(0, 4)):  # background
            dets.append([*_box(rng, 10, 80), rng.random() * 0.7, rng.integers(0, nc)])
        results.append(ImageResult(np.array(dets, float).reshape(-1, 6), np.array(gts, float).reshape(-1, 5),
                                   np.array(crowd, float).reshape(-1, 5)))
    return results


def _pycocotools(results, nc, conf_thres=0.25, max_det=100):
    """mAP50-95 and mAP50 at max_det, and the operating point (tp, fp, ignored) at IoU 0.5 and 100 detections,
    from COCOeval; `ImageResult.ignore` rows become iscrowd=1 annotations."""
    images, anns, dets = [], [], []
    for i, r in enumerate(results):
        images.append({"id": i, "width": 640, "height": 640})
        for rows, crowd in ((r.gts, 0), (r.ignore, 1)):
            for g in rows:
                w, h = g[3] - g[1], g[4] - g[2]
                anns.append({"id": len(anns) + 1, "image_id": i, "category_id": int(g[0]),
                             "bbox": [g[1], g[2], w, h], "area": w * h, "iscrowd": crowd})
        for d in r.dets:
            dets.append({"image_id": i, "category_id": int(d[5]),
                         "bbox": [d[0], d[1], d[2] - d[0], d[3] - d[1]], "score": float(d[4])})
    gt = COCO()
    gt.dataset = {"images": images, "annotations": anns, "categories": [{"id": c} for c in range(nc)]}
    with contextlib.redirect_stdout(io.StringIO()):
        gt.createIndex()
        dt = gt.loadRes(dets)
        ev = COCOeval(gt, dt, "bbox")
        ev.params.maxDets = [1, 10, 100]
        ev.evaluate()
        ev.accumulate()
    prec = ev.eval["precision"][:, :, :, 0, [1, 10, 100].index(max_det)]  # (T, R, K), area "all"
    tp = fp = ign = 0
    for e in ev.evalImgs:
        if e is None or e["aRng"] != ev.params.areaRng[0]:
            continue
        op = np.asarray(e["dtScores"]) >= conf_thres
        matched, ignored = e["dtMatches"][0] > 0, e["dtIgnore"][0].astype(bool)
        tp += int((op & matched & ~ignored).sum())
        fp += int((op & ~matched & ~ignored).sum())
        ign += int((op & ignored).sum())

    def mean_valid(p):
        return float(np.mean(p[p > -1])) if (p > -1).any() else -1.0

    return mean_valid(prec), mean_valid(prec[0]), (tp, fp, ign)


@pytest.mark.parametrize("seed,nc", [(0, 1), (1, 1), (2, 3)])
def test_map_matches_pycocotools(seed, nc):
    rng = np.random.default_rng(seed)
    results = _random_set(rng, 60, nc)
    ours = evaluate(results, nc)
    coco_5095, coco_50, counts = _pycocotools(results, nc)
    assert abs(ours.map50_95 - coco_5095) <= 0.002
    assert abs(ours.map50 - coco_50) <= 0.002
    assert (ours.tp, ours.fp, ours.ignored_detections) == counts
    assert 0.05 < ours.map50_95 < 0.99  # a non-trivial set, so the comparison means something


def test_max_det_caps_like_pycocotools():
    rng = np.random.default_rng(5)
    results = _random_set(rng, 30, 1)
    ours = evaluate(results, 1, max_det=10)
    coco_5095, _, _ = _pycocotools(results, 1, max_det=10)
    assert abs(ours.map50_95 - coco_5095) <= 0.002
    assert ours.map50_95 < evaluate(results, 1, max_det=100).map50_95 - 0.01  # the cap really bit


@pytest.mark.parametrize("seed,nc", [(0, 1), (1, 1), (2, 1), (3, 2)])
def test_crowd_map_and_counts_match_pycocotools(seed, nc):
    results = _crowd_set(np.random.default_rng(seed), 60, nc)
    ours = evaluate(results, nc, conf_thres=0.25)
    coco_5095, coco_50, (tp, fp, ign) = _pycocotools(results, nc, 0.25)
    assert abs(ours.map50_95 - coco_5095) <= 0.002
    assert abs(ours.map50 - coco_50) <= 0.002
    assert (ours.tp, ours.fp, ours.ignored_detections) == (tp, fp, ign)
    assert ours.ignored_detections > 20 and ours.ignored_boxes == sum(len(r.ignore) for r in results)
    plain = evaluate([ImageResult(r.dets, r.gts) for r in results], nc, conf_thres=0.25)
    assert ours.map50_95 > plain.map50_95 + 0.01  # the crowd regions really changed the score
    assert plain.fp == ours.fp + ours.ignored_detections and plain.tp == ours.tp


def test_only_crowd_detections_on_crowd_only_images_match_pycocotools():
    rng = np.random.default_rng(9)
    results = _crowd_set(rng, 40, 1)
    for r in results[::2]:  # half the images hold only ignore regions and detections on them
        r.gts = np.zeros((0, 5))
        r.dets = np.array([[*_inside(rng, c[1:5]), rng.random(), 0] for c in r.ignore]).reshape(-1, 6)
    ours = evaluate(results, 1)
    coco_5095, coco_50, (tp, fp, ign) = _pycocotools(results, 1)
    assert abs(ours.map50_95 - coco_5095) <= 0.002 and abs(ours.map50 - coco_50) <= 0.002
    assert (ours.tp, ours.fp, ours.ignored_detections) == (tp, fp, ign)


def test_operating_point_counts_and_paper_rates():
    gts = np.array([[0, 0, 0, 10, 10], [0, 20, 0, 30, 10], [0, 40, 0, 50, 10], [0, 60, 0, 70, 10]], float)
    dets = np.array([
        [0, 0, 10, 10, 0.9, 0],     # TP
        [0.5, 0, 10, 10, 0.8, 0],   # duplicate of the first: FP
        [20, 0, 30, 10, 0.7, 0],    # TP
        [100, 0, 110, 10, 0.6, 0],  # background: FP
        [40, 0, 50, 10, 0.1, 0],    # below the operating threshold: its truth counts as FN
    ], float)
    m = evaluate([ImageResult(dets, gts)], nc=1, conf_thres=0.25)
    assert (m.tp, m.fp, m.fn, m.instances) == (2, 2, 2, 4)
    assert m.precision == pytest.approx(0.5) and m.recall == pytest.approx(0.5)
    assert m.fn_rate == pytest.approx(2 / 4) and m.fp_rate == pytest.approx(2 / 4)  # both over instances


def test_perfect_detections_score_one_and_empty_set_scores_zero():
    gts = np.array([[0, 0, 0, 10, 10], [0, 20, 20, 40, 50]], float)
    dets = np.array([[0, 0, 10, 10, 0.9, 0], [20, 20, 40, 50, 0.8, 0]], float)
    m = evaluate([ImageResult(dets, gts)], nc=1)
    assert m.map50 == pytest.approx(1.0) and m.map50_95 == pytest.approx(1.0)
    empty = evaluate([ImageResult(np.zeros((0, 6)), gts)], nc=1)
    assert empty.map50 == 0.0 and empty.fn == 2 and empty.recall == 0.0


def test_matching_takes_the_best_free_truth():
    gts = np.array([[0, 0, 10, 10], [2, 0, 12, 10]], float)
    dets = np.array([[2, 0, 12, 10], [0, 0, 10, 10]], float)
    tp = match_detections(dets, gts, np.array([0.5, 0.95]))
    assert tp.all()
    assert box_iou_xyxy(dets, gts)[0, 1] == pytest.approx(1.0)
