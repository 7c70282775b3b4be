"""nms: against a plain-Python reference written from yolov5's documented behaviour, on random inputs."""

import numpy as np
import pytest

from edge_runtime import fastpath
from edge_runtime.nms import MAX_WH, NmsStats, non_max_suppression


@pytest.fixture(autouse=True, params=["reference", pytest.param("compiled", marks=pytest.mark.skipif(
    fastpath.kernels is None, reason=fastpath.description))])
def implementation(request, monkeypatch):
    """Every test here runs on both: the numpy definition, and the compiled kernel the loop uses."""
    if request.param == "reference":
        monkeypatch.setattr(fastpath, "kernels", None)
    return request.param


def reference_nms(pred, conf_thres, iou_thres, agnostic=False, max_det=300, max_nms=30000, classes=None):
    """yolov5 non_max_suppression (multi_label=False), one box at a time."""
    out = []
    for image in pred:
        cands = []
        for row in image:
            x, y, w, h, obj = (float(v) for v in row[:5])
            if obj <= conf_thres:
                continue
            cls_scores = [obj * float(c) for c in row[5:]]
            best = max(range(len(cls_scores)), key=lambda k: (cls_scores[k], -k))
            conf = cls_scores[best]
            if conf <= conf_thres or (classes is not None and best not in classes):
                continue
            cands.append([x - w / 2, y - h / 2, x + w / 2, y + h / 2, conf, float(best)])
        cands.sort(key=lambda c: -c[4])  # stable: ties keep input order
        cands = cands[:max_nms]
        kept = []
        for c in cands:
            off = 0 if agnostic else c[5] * MAX_WH
            ok = True
            for k in kept:
                koff = 0 if agnostic else k[5] * MAX_WH
                a = [c[0] + off, c[1] + off, c[2] + off, c[3] + off]
                b = [k[0] + koff, k[1] + koff, k[2] + koff, k[3] + koff]
                iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
                ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
                inter = iw * ih
                union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
                if union > 0 and inter / union > iou_thres:
                    ok = False
                    break
            if ok:
                kept.append(c)
        out.append(np.array(kept[:max_det], np.float32).reshape(-1, 6))
    return out


def random_pred(rng, n=400, nc=1, batch=1, size=416):
    xy = rng.uniform(0, size, (batch, n, 2))
    clusters = rng.uniform(0, size, (batch, 8, 2))  # many overlapping boxes, as a real head produces
    near = clusters[:, rng.integers(0, 8, n)] + rng.normal(0, 6, (batch, n, 2))
    xy = np.where(rng.random((batch, n, 1)) < 0.7, near, xy)
    wh = rng.uniform(8, 120, (batch, n, 2))
    scores = rng.random((batch, n, 1 + nc)) ** 2
    return np.concatenate((xy, wh, scores), 2).astype(np.float32)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("nc", [1, 3])
def test_matches_reference(seed, nc):
    rng = np.random.default_rng(seed)
    pred = random_pred(rng, nc=nc, batch=2)
    conf, iou = rng.uniform(0.05, 0.5), rng.uniform(0.3, 0.7)
    got = non_max_suppression(pred, conf, iou)
    want = reference_nms(pred, conf, iou)
    for g, w in zip(got, want):
        assert g.shape == w.shape
        np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("seed", range(3))
def test_agnostic_and_class_filter_match_reference(seed):
    rng = np.random.default_rng(100 + seed)
    pred = random_pred(rng, nc=3)
    for kwargs in ({"agnostic": True}, {"classes": [0, 2]}):
        got = non_max_suppression(pred, 0.1, 0.45, **kwargs)[0]
        want = reference_nms(pred, 0.1, 0.45, **kwargs)[0]
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-3)


def test_classes_do_not_suppress_each_other():
    box = [100, 100, 50, 50, 0.9]
    pred = np.array([[box + [0.9, 0.1], box + [0.1, 0.8]]], np.float32)
    assert len(non_max_suppression(pred, 0.25, 0.45)[0]) == 2
    assert len(non_max_suppression(pred, 0.25, 0.45, agnostic=True)[0]) == 1


def test_score_is_objectness_times_class_and_boxes_are_xyxy():
    pred = np.array([[[100, 50, 20, 10, 0.5, 0.8]]], np.float32)
    (det,) = non_max_suppression(pred, 0.25, 0.45)
    np.testing.assert_allclose(det, [[90, 45, 110, 55, 0.4, 0]], atol=1e-6)
    assert len(non_max_suppression(pred, 0.45, 0.45)[0]) == 0  # 0.4 is below 0.45


def test_max_det_truncation_is_counted():
    rng = np.random.default_rng(7)
    xy = np.stack(np.meshgrid(np.arange(20) * 30.0, np.arange(20) * 30.0), -1).reshape(-1, 2)  # 400 disjoint boxes
    pred = np.concatenate((xy, np.full((400, 2), 10.0), rng.uniform(0.5, 1, (400, 2))), 1)[None].astype(np.float32)
    stats = NmsStats()
    out = non_max_suppression(pred, 0.1, 0.45, max_det=50, stats=stats)[0]
    assert len(out) == 50 and stats.truncated_max_det == 1 and stats.truncated == 1
    assert np.all(np.diff(out[:, 4]) <= 0)  # the best 50
    non_max_suppression(pred, 0.1, 0.45, max_det=1000, stats=stats)
    assert stats.truncated_max_det == 1 and stats.images == 2 and stats.kept == 450


def test_max_nms_truncation_is_counted_and_keeps_the_best():
    rng = np.random.default_rng(8)
    pred = random_pred(rng, n=500)
    stats = NmsStats()
    got = non_max_suppression(pred, 0.01, 0.45, max_nms=100, stats=stats)[0]
    assert stats.truncated_max_nms == 1
    np.testing.assert_allclose(got, reference_nms(pred, 0.01, 0.45, max_nms=100)[0], rtol=1e-5, atol=1e-3)


def test_empty_and_degenerate_inputs():
    assert non_max_suppression(np.zeros((1, 0, 6), np.float32))[0].shape == (0, 6)
    zero_area = np.array([[[10, 10, 0, 0, 0.9, 1.0], [10, 10, 0, 0, 0.8, 1.0]]], np.float32)
    assert len(non_max_suppression(zero_area, 0.25, 0.45)[0]) == 2  # IoU of empty boxes is undefined: keep
    with pytest.raises(ValueError, match=r"\(B, N, 5\+nc\)"):
        non_max_suppression(np.zeros((10, 6), np.float32))
    with pytest.raises(ValueError, match="thresholds"):
        non_max_suppression(np.zeros((1, 1, 6), np.float32), conf_thres=2)


def test_multi_label_keeps_every_class_above_threshold():
    pred = np.array([[[100, 100, 50, 50, 1.0, 0.9, 0.8, 0.1]]], np.float32)
    got = non_max_suppression(pred, 0.25, 0.45, multi_label=True)[0]
    assert sorted(got[:, 5].tolist()) == [0.0, 1.0]
