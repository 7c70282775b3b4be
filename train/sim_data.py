"""DATA=sim: render the synthetic warehouse once into the cache, as a training set and a held-out validation set.

The training images come from `seed`, the validation images from `val_seed`, each written by sim's own
YOLO dataset writer (`coldpick sim dataset`) into its own folder under cache/sim/, named by counts and seed.
A folder is reused when its manifest says it is complete; a render that is interrupted leaves only a
`.partial` folder behind, which the next run replaces.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

log = logging.getLogger("coldpick.train.sim")


def _render(folder: Path, n_train: int, n_val: int, seed: int, workers: int) -> Path:
    """A complete sim dataset in folder (rendered now unless already there)."""
    from sim.dataset import DEFAULT_BOXES, DatasetSpec, write_dataset

    manifest = folder / "manifest.json"
    if manifest.is_file():
        m = json.loads(manifest.read_text())
        splits = m.get("splits", {})
        same = splits.get("train", {}).get("images") == n_train and splits.get("val", {}).get("images") == n_val
        if same and m.get("label_boxes", "carton") == DEFAULT_BOXES:
            log.info("reusing rendered dataset %s", folder)
            return folder
        if same:
            log.info("%s has %s labels, not %s: rendering it again", folder, m.get("label_boxes", "carton"),
                     DEFAULT_BOXES)
    partial = folder.with_name(folder.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    log.info("rendering %d + %d synthetic images (seed %d) into %s", n_train, n_val, seed, folder)
    write_dataset(DatasetSpec(partial, n_train, n_val, seed=seed), workers=workers)
    shutil.rmtree(folder, ignore_errors=True)
    partial.rename(folder)
    # data.yaml names its absolute root; the rename moved it
    text = (folder / "data.yaml").read_text().replace(json.dumps(str(partial.resolve())), json.dumps(str(folder.resolve())))
    (folder / "data.yaml").write_text(text)
    return folder


def sim_val_dataset(cache_dir: str | Path, n_val: int, val_seed: int, workers: int | None = None) -> Path:
    """Path of the data.yaml of the held-out sim set alone (seed `val_seed`, n_val images in its val split):
    what `coldpick eval --data sim` scores, without rendering a training set it does not use."""
    workers = workers or min(2, os.cpu_count() or 1)
    return _render(Path(cache_dir) / "sim" / f"val-s{val_seed}-n{n_val}", 1, n_val, val_seed, workers) / "data.yaml"


def sim_dataset(cache_dir: str | Path, n_train: int, n_val: int, seed: int, val_seed: int,
                workers: int | None = None) -> Path:
    """Path of a data.yaml whose train split is sim seed `seed` and whose val split is sim seed `val_seed`."""
    from sim.dataset import DEFAULT_BOXES

    if seed == val_seed:
        from train.errors import TrainError

        raise TrainError(f"--sim-seed and --sim-val-seed are both {seed}: the validation set must be held out")
    root = Path(cache_dir) / "sim"
    workers = workers or min(2, os.cpu_count() or 1)
    train_dir = _render(root / f"train-s{seed}-n{n_train}", n_train, 1, seed, workers)
    val_dir = sim_val_dataset(cache_dir, n_val, val_seed, workers).parent
    tag = f"coldpick-sim-train-s{seed}-n{n_train}-val-s{val_seed}-n{n_val}-{DEFAULT_BOXES}"
    yaml_path = root / f"{tag}.yaml"
    yaml_path.write_text(
        "# DATA=sim: training and held-out validation scenes from different seeds (train/sim_data.py)\n"
        f"path: {json.dumps(str(root.resolve()))}\n"
        f"train: {json.dumps(str((train_dir / 'images' / 'train').resolve()))}\n"
        f"val: {json.dumps(str((val_dir / 'images' / 'val').resolve()))}\n"
        "nc: 1\nnames: ['carton']\n"
        f"tag: {tag}\n"
    )
    return yaml_path
