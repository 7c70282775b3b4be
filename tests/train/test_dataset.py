"""YOLO dataset reading: good layouts load, bad ones fail with a DataError that names the file and the problem."""

import cv2
import numpy as np
import pytest

from train.augment import AugmentConfig, mosaic4, training_sample, xywhn_to_xyxy
from train.dataset import ImageSet, label_path, load_data_yaml, read_labels
from train.errors import DataError


def _dataset(root, labels=("0 0.5 0.5 0.2 0.3",), n=3, size=(120, 200)):
    for split in ("train", "val"):
        (root / "images" / split).mkdir(parents=True)
        (root / "labels" / split).mkdir(parents=True)
        for i in range(n):
            img = np.full((*size, 3), 40 * i, np.uint8)
            cv2.imwrite(str(root / "images" / split / f"{i}.png"), img)
            (root / "labels" / split / f"{i}.txt").write_text("\n".join(labels) + "\n")
    yaml = root / "data.yaml"
    yaml.write_text("path: .\ntrain: images/train\nval: images/val\nnc: 1\nnames: [carton]\n")
    return yaml


def test_good_dataset_loads(tmp_path):
    spec = load_data_yaml(_dataset(tmp_path))
    assert (len(spec.train), len(spec.val), spec.nc, spec.names) == (3, 3, 1, ("carton",))
    data = ImageSet(spec.train, spec.nc, imgsz=100)
    assert data.image(0).shape == (60, 100, 3)  # long side resized to imgsz
    assert data.instances == 3
    assert label_path(spec.train[0]) == tmp_path / "labels" / "train" / "0.txt"


def test_missing_folder_is_named(tmp_path):
    yaml = _dataset(tmp_path)
    yaml.write_text("path: .\ntrain: images/nope\nval: images/val\nnc: 1\nnames: [carton]\n")
    with pytest.raises(DataError, match=r"`train` points at .*images/nope, which does not exist"):
        load_data_yaml(yaml)


def test_missing_yaml_and_missing_key(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        load_data_yaml(tmp_path / "absent.yaml")
    yaml = _dataset(tmp_path)
    yaml.write_text("train: images/train\nnc: 1\n")
    with pytest.raises(DataError, match="missing key `val`"):
        load_data_yaml(yaml)


def test_empty_dataset_is_refused(tmp_path):
    (tmp_path / "images" / "train").mkdir(parents=True)
    (tmp_path / "images" / "val").mkdir(parents=True)
    yaml = tmp_path / "data.yaml"
    yaml.write_text("path: .\ntrain: images/train\nval: images/val\nnc: 1\nnames: [carton]\n")
    with pytest.raises(DataError, match="`train` holds no images"):
        load_data_yaml(yaml)


@pytest.mark.parametrize("line,match", [
    ("1 0.5 0.5 0.2 0.2", r"0\.txt:1: class 1 out of range \(dataset has nc=1"),
    ("0 1.5 0.5 0.2 0.2", r"0\.txt:1: box .* out of range"),
    ("0 0.5 0.5 0 0.2", r"out of range"),
    ("0 0.5 0.5 0.2", r"expected 5 numbers"),
    ("0 0.5 abc 0.2 0.2", r"not a number"),
])
def test_bad_labels_name_file_and_line(tmp_path, line, match):
    spec = load_data_yaml(_dataset(tmp_path, labels=(line,)))
    with pytest.raises(DataError, match=match):
        ImageSet(spec.train, spec.nc, imgsz=64)


def test_nc_names_mismatch(tmp_path):
    yaml = _dataset(tmp_path)
    yaml.write_text("path: .\ntrain: images/train\nval: images/val\nnc: 2\nnames: [carton]\n")
    with pytest.raises(DataError, match="`names` has 1 entries but `nc` is 2"):
        load_data_yaml(yaml)


def test_missing_label_file_is_background(tmp_path):
    yaml = _dataset(tmp_path)
    (tmp_path / "labels" / "train" / "1.txt").unlink()
    assert read_labels(tmp_path / "labels" / "train" / "1.txt", 1).shape == (0, 5)
    assert ImageSet(load_data_yaml(yaml).train, 1, 64).instances == 2


def test_augmented_boxes_follow_the_pixels(tmp_path):
    """A white box on black must stay exactly under its label through mosaic, affine and flip."""
    root = tmp_path
    (root / "images").mkdir()
    (root / "labels").mkdir()
    for i in range(4):
        img = np.zeros((180, 320, 3), np.uint8)
        x1, y1, x2, y2 = 40 + 30 * i, 30 + 10 * i, 140 + 30 * i, 110 + 10 * i
        img[y1:y2, x1:x2] = 255
        cv2.imwrite(str(root / "images" / f"{i}.png"), img)
        (root / "labels" / f"{i}.txt").write_text(
            f"0 {(x1 + x2) / 2 / 320} {(y1 + y2) / 2 / 180} {(x2 - x1) / 320} {(y2 - y1) / 180}\n")
    data = ImageSet(tuple(sorted((root / "images").glob("*.png"))), 1, imgsz=320)
    cfg = AugmentConfig(hsv_h=0, hsv_s=0, hsv_v=0)
    canvas, boxes = mosaic4(data, 0, (192, 320), np.random.default_rng(3))
    assert canvas.shape == (384, 640, 3) and len(boxes) >= 1
    for seed in range(12):
        img, labels = training_sample(data, seed % 4, (192, 320), cfg, np.random.default_rng(seed))
        assert img.shape == (192, 320, 3)
        white = img[..., 0] > 200
        for box in xywhn_to_xyxy(labels, 320, 192):
            x1, y1, x2, y2 = np.round(box[1:]).astype(int)
            assert white[y1 + 1:y2 - 1, x1 + 1:x2 - 1].mean() > 0.95  # the label covers white pixels...
            outside = [white[y1 - 3:y1 - 1, x1:x2] if y1 >= 3 else None, white[y2 + 1:y2 + 3, x1:x2],
                       white[y1:y2, x1 - 3:x1 - 1] if x1 >= 3 else None, white[y1:y2, x2 + 1:x2 + 3]]
            for strip in outside:  # ...and just outside each edge it is dark (or the image ends)
                assert strip is None or strip.size == 0 or strip.mean() < 0.05
