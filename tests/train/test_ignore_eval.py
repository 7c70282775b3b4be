"""Ignore regions in evaluation: COCO crowd semantics on hand-built cases, sim truth loaded right, `coldpick eval`.

The comparison with pycocotools (iscrowd=1) on random and adversarial sets is in test_metrics.py.
"""

import json
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from train.dataset import label_path, labels_to_px, load_data_yaml, read_labels
from train.errors import DataError
from train.evaluate import read_truth, read_truths, truth_path
from train.metrics import ImageResult, box_ioa_xyxy, evaluate, match_with_ignore

# ---- hand-built cases ------------------------------------------------------------------------------------


def test_intersection_over_the_detection_area():
    region = np.array([[0, 0, 100, 100]], float)
    dets = np.array([[10, 10, 30, 30], [50, 50, 150, 150], [0, 0, 200, 200], [300, 300, 310, 310]], float)
    np.testing.assert_allclose(box_ioa_xyxy(dets, region)[:, 0], [1.0, 0.25, 0.25, 0.0])


def test_a_detection_on_an_ignore_region_is_neither_tp_nor_fp():
    gts = np.array([[0, 0, 0, 10, 10]], float)
    ignore = np.array([[0, 100, 0, 200, 100]], float)
    dets = np.array([
        [0, 0, 10, 10, 0.5, 0],        # TP
        [120, 10, 140, 40, 0.9, 0],    # a small piece inside the region (IoU 0.06, IoA 1): ignored
        [100, 0, 200, 100, 0.8, 0],    # the region itself: ignored, one region takes any number
        [150, 0, 260, 100, 0.7, 0],    # half outside it (IoA 50/110 < 0.5): a false positive
    ], float)
    m = evaluate([ImageResult(dets, gts, ignore)], nc=1, conf_thres=0.25)
    assert (m.tp, m.fp, m.fn, m.instances, m.ignored_detections, m.ignored_boxes) == (1, 1, 0, 1, 2, 1)
    assert m.precision == pytest.approx(0.5) and m.recall == 1.0
    # The FP outranks the TP, so AP = 0.5; without the region the two ignored ones would outrank it too.
    assert m.map50 == pytest.approx(0.5, abs=0.01)
    plain = evaluate([ImageResult(dets, gts)], nc=1, conf_thres=0.25)
    assert (plain.tp, plain.fp, plain.ignored_detections) == (1, 3, 0) and plain.map50 < 0.3


def test_the_truth_wins_over_an_overlapping_region_and_a_duplicate_falls_to_the_region():
    gts = np.array([[0, 10, 10, 50, 50]], float)
    ignore = np.array([[0, 0, 0, 60, 60]], float)  # a hidden carton behind the labelled one
    dets = np.array([[10, 10, 50, 50], [12, 10, 52, 50], [200, 200, 220, 220]], float)
    tp, ign = match_with_ignore(dets, gts[:, 1:], ignore[:, 1:], np.array([0.5, 0.95]))
    assert tp[:, 0].tolist() == [True, False, False]  # the first takes the truth, not the region
    assert ign[:, 0].tolist() == [False, True, False]  # the duplicate is absorbed; background stays FP
    assert tp[:, 1].tolist() == [True, False, False] and ign[:, 1].tolist() == [False, True, False]


def test_an_ignore_region_is_never_a_miss_and_a_class_is_scored_only_by_its_own_truth():
    ignore = np.array([[0, 0, 0, 50, 50]], float)
    m = evaluate([ImageResult(np.zeros((0, 6)), np.zeros((0, 5)), ignore)], nc=1)
    assert (m.instances, m.fn, m.fp, m.map50, m.ignored_boxes) == (0, 0, 0, 0.0, 1)
    gts = np.array([[1, 100, 100, 150, 150]], float)
    dets = np.array([[0, 0, 50, 50, 0.9, 1], [100, 100, 150, 150, 0.8, 1]], float)  # class 1 on a class-0 region
    m2 = evaluate([ImageResult(dets, gts, ignore)], nc=2)
    assert (m2.tp, m2.fp, m2.ignored_detections) == (1, 1, 0)


# ---- the sim truth files ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_small(tmp_path_factory) -> Path:
    """A real coldpick sim dataset, 4 val images at 320x180 (about a third of the cartons ignore-flagged)."""
    from sim.dataset import DatasetSpec, write_dataset

    out = tmp_path_factory.mktemp("simj") / "ds"
    write_dataset(DatasetSpec(out, 1, 4, seed=3, width=320), progress=False)
    return out


def test_truth_boxes_follow_the_label_rule(sim_small):
    """The labelled cartons of truth/, converted as the ignore regions are, reproduce labels/ to 1e-3 px."""
    spec = load_data_yaml(sim_small / "data.yaml")
    truths = read_truths(list(spec.val))
    assert truths is not None and sum(len(t.regions) for t in truths) >= 5
    for img, t in zip(spec.val, truths):
        assert truth_path(img) == sim_small / "truth" / "val" / (img.stem + ".json")
        doc = json.loads(truth_path(img).read_text())
        assert doc["label_boxes"] == "front"  # the default: labels are the visible front faces
        kept = [c["left"]["front_xyxy_px"] for c in doc["cartons"] if c["left"]["front_label"]]
        edges = np.clip(np.array(kept, float).reshape(-1, 4), -0.5, [319.5, 179.5] * 2) + 0.5
        labels = labels_to_px(read_labels(label_path(img), 1), 320, 180)[:, 1:]
        np.testing.assert_allclose(np.sort(edges, 0), np.sort(labels, 0), atol=1e-3)
        assert t.labelled == len(labels) and t.size_wh == (320, 180)
        assert (t.regions[:, 1:] >= 0).all() and (t.regions[:, [3]] <= 320).all() and (t.regions[:, [4]] <= 180).all()
        # the image may have been resized since: the regions scale with it
        np.testing.assert_allclose(t.regions_px(640, 360)[:, 1:], t.regions[:, 1:] * 2)
        # every visible carton whose front is not labelled is a region, as its whole visible box
        hidden = [c["left"]["xyxy_px"] for c in doc["cartons"] if not c["left"]["front_label"]
                  and c["left"]["xyxy_px"][0] is not None]
        regions = np.clip(np.array(hidden, float).reshape(-1, 4), -0.5, [319.5, 179.5] * 2) + 0.5
        np.testing.assert_allclose(np.sort(t.regions[:, 1:], 0), np.sort(regions, 0), atol=1e-6)


@pytest.mark.parametrize("text,message", [
    ("{not json", "not valid JSON"),
    ('{"image_size": [320, 180]}', "'cartons' list"),
    ('{"cartons": [], "image_size": [320]}', "'image_size' must be"),
    ('{"cartons": [{"left": {"xyxy_px": [0, 0, 5, 5]}}], "image_size": [320, 180]}', "carton 0 has no 'left'"),
    ('{"cartons": [{"left": {"xyxy_px": [9, 0, 5, 5], "ignore": true}}], "image_size": [320, 180]}',
     "carton 0 'xyxy_px' must be"),
])
def test_a_malformed_truth_file_is_one_line_naming_it(tmp_path, text, message):
    bad = tmp_path / "truth" / "val" / "000000.json"
    bad.parent.mkdir(parents=True)
    bad.write_text(text)
    with pytest.raises(DataError, match=message) as err:
        read_truth(bad)
    assert str(bad) in str(err.value) and "\n" not in str(err.value)


# ---- `coldpick eval` end to end, through the edge runtime's Detector ------------------------------------

W, H = 320, 192  # the image is the model input: the letterbox is the identity, so boxes are exact


def _fixed_model(path: Path, boxes_xyxy: list, conf: float = 0.9) -> Path:
    """A yolov5-layout ONNX that outputs the same detections for any input (xywh, obj, cls per row)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    rows = [[(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1, conf - 0.01 * i, 1.0]
            for i, (x1, y1, x2, y2) in enumerate(boxes_xyxy)]
    out = np.array([rows], np.float32)
    graph = helper.make_graph(
        [helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
         helper.make_node("Mul", ["m", "zero"], ["z"]),
         helper.make_node("Add", ["z", "boxes"], ["output0"])],
        "fixed",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, H, W])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out.shape))],
        [numpy_helper.from_array(np.zeros((), np.float32), "zero"), numpy_helper.from_array(out, "boxes")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    helper.set_model_props(model, {"stride": "32", "names": "{0: 'carton'}"})
    onnx.save(model, str(path))
    return path


LABELLED = [(20, 20, 100, 100), (120, 20, 200, 100)]
IGNORED = (220, 40, 319, 150)  # pixel-centre truth box; as a region, 220.5..319.5 x 40.5..150.5 px edges


def _hand_dataset(root: Path, with_truth: bool = True) -> Path:
    for sub in ("images/val", "labels/val", "images/train", "labels/train"):
        (root / sub).mkdir(parents=True)
    img = np.full((H, W, 3), 128, np.uint8)
    for split in ("val", "train"):
        cv2.imwrite(str(root / "images" / split / "000000.png"), img)
        (root / "labels" / split / "000000.txt").write_text("".join(
            f"0 {(x1 + x2) / 2 / W:.6f} {(y1 + y2) / 2 / H:.6f} {(x2 - x1) / W:.6f} {(y2 - y1) / H:.6f}\n"
            for x1, y1, x2, y2 in LABELLED))
    if with_truth:
        (root / "truth" / "val").mkdir(parents=True)
        cartons = [{"left": {"xyxy_px": [x1 - 0.5, y1 - 0.5, x2 - 0.5, y2 - 0.5], "ignore": False}}
                   for x1, y1, x2, y2 in LABELLED]
        cartons.append({"left": {"xyxy_px": list(IGNORED), "ignore": True}})
        (root / "truth" / "val" / "000000.json").write_text(json.dumps({"image_size": [W, H], "cartons": cartons}))
    (root / "data.yaml").write_text(f"path: {root}\ntrain: images/train\nval: images/val\nnc: 1\nnames: ['carton']\n")
    return root / "data.yaml"


def _eval_cli(model: Path, data: Path, out: Path, *extra) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "edge_runtime.cli", "eval", "--model", str(model), "--data",
                           str(data), "--threads", "1", "--no-progress", "--json", "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=120)


def test_eval_scores_ignore_regions_from_truth_and_no_ignore_gives_the_plain_protocol(tmp_path):
    # The highest-scoring detection sits on the ignored carton, as a detector finding its visible part would.
    model = _fixed_model(tmp_path / "fixed.onnx", [(222, 42, 316, 148), *LABELLED])
    data = _hand_dataset(tmp_path / "ds")
    runs = {}
    for name, extra in (("ignore", ()), ("plain", ("--no-ignore",))):
        proc = _eval_cli(model, data, tmp_path / name, *extra)
        assert proc.returncode == 0, proc.stderr
        runs[name] = (json.loads(proc.stdout.strip().splitlines()[-1]), proc.stdout + proc.stderr)
    ign, text = runs["ignore"]
    assert (ign["ignore_regions"], ign["ignored_boxes"], ign["ignored_detections"]) == (True, 1, 1)
    assert (ign["tp"], ign["fp"], ign["fn"], ign["instances"]) == (2, 0, 0, 2)
    assert ign["precision"] == 1.0 and ign["map50"] == pytest.approx(1.0) and ign["map50_95"] > 0.9
    assert "1 ignore-flagged cartons from truth/" in text
    plain, text = runs["plain"]
    assert (plain["ignore_regions"], plain["ignored_boxes"], plain["ignored_detections"]) == (False, 0, 0)
    assert (plain["tp"], plain["fp"], plain["fn"]) == (2, 1, 0)
    assert plain["precision"] == pytest.approx(2 / 3) and plain["map50"] < 0.8
    assert "--no-ignore" in text
    assert "plain" not in plain
    assert ign["plain"] == {k: plain[k] for k in ign["plain"]}  # one run also reports what --no-ignore would

    # A YOLO dataset without truth/ is scored exactly as --no-ignore scores a sim one.
    bare = _eval_cli(model, _hand_dataset(tmp_path / "bare", with_truth=False), tmp_path / "bare-out")
    assert bare.returncode == 0, bare.stderr
    summary = json.loads(bare.stdout.strip().splitlines()[-1])
    assert "has no truth/" in bare.stdout
    for key in ("map50", "map50_95", "precision", "recall", "tp", "fp", "fn", "ignore_regions", "ignored_boxes"):
        assert summary[key] == plain[key], key


def test_eval_refuses_a_broken_truth_folder_in_one_line(tmp_path):
    model = _fixed_model(tmp_path / "fixed.onnx", LABELLED)
    data = _hand_dataset(tmp_path / "ds")
    truth = tmp_path / "ds" / "truth" / "val" / "000000.json"
    truth.write_text('{"cartons": [{"left": 3}], "image_size": [320, 192]}')
    proc = _eval_cli(model, data, tmp_path / "out")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"truth file {truth}: carton 0 has no 'left'" in proc.stderr
    # A second image without a truth file: a partial truth/ is refused, --no-ignore still runs.
    cv2.imwrite(str(tmp_path / "ds" / "images" / "val" / "000001.png"), np.zeros((H, W, 3), np.uint8))
    truth.write_text('{"cartons": [], "image_size": [320, 192]}')
    proc = _eval_cli(model, data, tmp_path / "out")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "truth/val/000001.json is missing (1 of 2 images have none)" in proc.stderr
    assert _eval_cli(model, data, tmp_path / "out", "--no-ignore").returncode == 0


def test_eval_on_sim_renders_the_held_out_set_only(tmp_path):
    # `--data sim` scores the val split: the 2000-image training set that `train --data sim` would render is
    # not rendered for it (it once was, minutes of rendering before the first score).
    model = _fixed_model(tmp_path / "fixed.onnx", LABELLED)
    cache = tmp_path / "cache"
    proc = _eval_cli(model, "sim", tmp_path / "ev", "--sim-val", "2", "--cache-dir", str(cache))
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (cache / "sim").iterdir()) == ["val-s1000-n2"]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["images"] == 2


def test_a_bad_model_is_refused_before_any_data_is_read(tmp_path):
    (tmp_path / "notes.txt").write_text("not a model")
    (tmp_path / "bad.onnx").write_text("not a model")
    cache = tmp_path / "cache"
    for model, pattern in (("nope.onnx", r"--model \S*nope\.onnx: no such file"),
                           ("notes.txt", r"expected a \.pt checkpoint or an \.onnx model"),
                           ("bad.onnx", r"ONNX Runtime cannot load it as a model")):
        proc = _eval_cli(tmp_path / model, "sim", tmp_path / "ev", "--cache-dir", str(cache))
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert re.search(pattern, proc.stderr.strip().splitlines()[-1]), proc.stderr
    assert not cache.exists()  # nothing rendered for a model that cannot be scored
