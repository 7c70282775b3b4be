"""YOLO-format datasets: read a data.yaml, find images and labels, validate them, and load images for training.

Layout (ultralytics/yolov5's): `data.yaml` has `path` (root, relative to the yaml), `train` and `val` (each a folder
of images, a .txt list of image paths, or a list of those, relative to `path`), `nc`, and `names`. The label of
`.../images/.../x.jpg` is `.../labels/.../x.txt`: one `cls cx cy w h` line per object, normalised to 0..1.
An image without a label file is a background image (no objects), as in yolov5.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from train.errors import DataError
from edge_runtime.errors import read_text

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
# Coordinates a hair outside 0..1 come from float rounding in other tools; beyond this they are errors.
COORD_TOLERANCE = 1e-3


@dataclass(frozen=True)
class DataSpec:
    """A parsed data.yaml: resolved image lists per split, class count and names."""

    yaml_path: Path
    root: Path
    train: tuple[Path, ...]
    val: tuple[Path, ...]
    nc: int
    names: tuple[str, ...]
    tag: str  # short dataset name that travels into checkpoints and ONNX metadata


def _resolve_split(entry, root: Path, key: str, yaml_path: Path) -> list[Path]:
    """Image paths of one split entry (folder, .txt list, or a list of those)."""
    entries = entry if isinstance(entry, list) else [entry]
    images: list[Path] = []
    for e in entries:
        if not isinstance(e, str):
            raise DataError(f"{yaml_path}: `{key}` must be a path or a list of paths, got {e!r}")
        p = Path(e) if Path(e).is_absolute() else root / e
        if p.is_dir():
            images += sorted(q for q in p.rglob("*") if q.suffix.lower() in IMAGE_SUFFIXES)
        elif p.is_file() and p.suffix == ".txt":
            for line in p.read_text().splitlines():
                line = line.strip()
                if line:
                    q = Path(line) if Path(line).is_absolute() else p.parent / line
                    images.append(q)
        else:
            raise DataError(f"{yaml_path}: `{key}` points at {p}, which does not exist (expected a folder of images "
                            "or a .txt list of image paths)")
    return images


def load_data_yaml(path: str | Path) -> DataSpec:
    """Parse and check a YOLO data.yaml; every problem is a DataError naming the file and the key."""
    import yaml  # the export extra; only the torch side reads data.yaml

    yaml_path = Path(path)
    if not yaml_path.is_file():
        raise DataError(f"data file {yaml_path} does not exist (give a YOLO data.yaml, or `sim`)")
    try:
        doc = yaml.safe_load(read_text(yaml_path, "data file", DataError))
    except yaml.YAMLError as exc:
        raise DataError(f"{yaml_path}: not valid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise DataError(f"{yaml_path}: expected a mapping with `train`, `val`, `nc`, `names`")
    for key in ("train", "val"):
        if key not in doc:
            raise DataError(f"{yaml_path}: missing key `{key}`")
    root = Path(doc.get("path") or ".")
    if not root.is_absolute():
        root = (yaml_path.parent / root).resolve()
    if not root.is_dir():
        raise DataError(f"{yaml_path}: `path` points at {root}, which is not a folder")
    names = doc.get("names")
    if isinstance(names, dict):  # ultralytics also writes {0: name, ...}
        names = [names[k] for k in sorted(names)]
    nc = doc.get("nc", len(names) if names else None)
    if not isinstance(nc, int) or nc < 1:
        raise DataError(f"{yaml_path}: `nc` must be a positive integer, got {nc!r}")
    if names is None:
        names = [f"class{i}" for i in range(nc)]
    if len(names) != nc:
        raise DataError(f"{yaml_path}: `names` has {len(names)} entries but `nc` is {nc}")
    train = _resolve_split(doc["train"], root, "train", yaml_path)
    val = _resolve_split(doc["val"], root, "val", yaml_path)
    for key, images in (("train", train), ("val", val)):
        if not images:
            raise DataError(f"{yaml_path}: `{key}` holds no images (looked for {', '.join(IMAGE_SUFFIXES)})")
    tag = str(doc.get("tag") or root.name)
    return DataSpec(yaml_path, root, tuple(train), tuple(val), nc, tuple(str(n) for n in names), tag)


def label_path(image_path: Path) -> Path:
    """yolov5's rule: the last `images` folder in the path becomes `labels`, the suffix becomes .txt."""
    parts = list(image_path.parts)
    for i in range(len(parts) - 2, -1, -1):
        if parts[i] == "images":
            parts[i] = "labels"
            break
    return Path(*parts).with_suffix(".txt")


def read_labels(path: Path, nc: int) -> np.ndarray:
    """(N, 5) float32 `cls cx cy w h` rows of one label file; a missing file means no objects."""
    if not path.is_file():
        return np.zeros((0, 5), np.float32)
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 5:
            raise DataError(f"{path}:{lineno}: expected 5 numbers `cls cx cy w h`, got {len(fields)}: {line!r}")
        try:
            values = [float(v) for v in fields]
        except ValueError:
            raise DataError(f"{path}:{lineno}: not a number in {line!r}") from None
        cls = values[0]
        if cls != int(cls) or not 0 <= cls < nc:
            raise DataError(f"{path}:{lineno}: class {fields[0]} out of range (dataset has nc={nc}: 0..{nc - 1})")
        cx, cy, w, h = values[1:]
        lo, hi = -COORD_TOLERANCE, 1 + COORD_TOLERANCE
        if not (lo <= cx <= hi and lo <= cy <= hi and 0 < w <= hi and 0 < h <= hi):
            raise DataError(f"{path}:{lineno}: box {cx} {cy} {w} {h} out of range (normalised cx cy w h in 0..1, "
                            "w and h > 0)")
        rows.append(values)
    return np.array(rows, np.float32).reshape(-1, 5)


def labels_to_px(labels_n: np.ndarray, w: int, h: int) -> np.ndarray:
    """(N, 5) normalised `cls cx cy w h` -> (N, 5) `cls x1 y1 x2 y2` in the pixels of a w x h image."""
    lab = np.asarray(labels_n, np.float64).reshape(-1, 5)
    out = lab.copy()
    out[:, 1], out[:, 3] = (lab[:, 1] - lab[:, 3] / 2) * w, (lab[:, 1] + lab[:, 3] / 2) * w
    out[:, 2], out[:, 4] = (lab[:, 2] - lab[:, 4] / 2) * h, (lab[:, 2] + lab[:, 4] / 2) * h
    return out


def read_image(path: Path) -> np.ndarray:
    """BGR uint8 image, or a DataError naming the file."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f"cannot read image {path} (missing or not an image)")
    return img


class ImageSet:
    """One split's images and labels, images resized so the long side is imgsz (kept in RAM when cache=True)."""

    def __init__(self, images: tuple[Path, ...], nc: int, imgsz: int, cache: bool = True):
        if not images:
            raise DataError("the dataset split holds no images")
        self.paths = list(images)
        self.nc = nc
        self.imgsz = imgsz
        self.labels = [read_labels(label_path(p), nc) for p in self.paths]
        self._cache: list[np.ndarray | None] = [None] * len(self.paths)
        self.cache = cache
        if cache:
            for i in range(len(self.paths)):
                self._cache[i] = self._load(i)

    def __len__(self) -> int:
        return len(self.paths)

    def _load(self, i: int) -> np.ndarray:
        img = read_image(self.paths[i])
        h, w = img.shape[:2]
        r = self.imgsz / max(h, w)
        if r != 1:
            # The same resize as the runtime's letterbox (bilinear, not INTER_AREA like yolov5's loader), so
            # training sees the pixels the edge box will: area averaging would hide sensor noise and aliasing.
            img = cv2.resize(img, (round(w * r), round(h * r)), interpolation=cv2.INTER_LINEAR)
        return img

    def image(self, i: int) -> np.ndarray:
        """Image i resized to long side imgsz, HxWx3 BGR uint8."""
        cached = self._cache[i]
        return cached if cached is not None else self._load(i)

    @property
    def instances(self) -> int:
        return int(sum(len(lab) for lab in self.labels))
