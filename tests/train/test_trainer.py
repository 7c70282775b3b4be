"""The training loop on 64 real synthetic images: the loss goes down, the outputs are there, resume is exact.

One short run (6 epochs of 4 batches at 128 px, `base` with its GIoU box loss, augmentation off so that the
loss measures optimisation alone) is shared by the tests; the resumed run repeats it in two sessions and must
end with the same weights. Full-length training stays out of CI (see docs/training.md). Alpha-DIoU (α = 3) is
not used here because it stays near its maximum until boxes overlap by IoU > 0.8, so a few iterations barely
move it (train/boxes.py; tests/train/test_loss.py checks its values by hand).
"""

import csv
import json
import logging
from dataclasses import replace

import numpy as np
import pytest
import torch

from models.checkpoint import load_checkpoint
from models.yolo import build_model
from sim.dataset import DatasetSpec, write_dataset
from train.augment import AugmentConfig, letterbox_labels
from train.config import TrainConfig
from train.dataset import ImageSet, load_data_yaml
from train.errors import TrainError
from train.loss import DetectionLoss
from train.trainer import CSV_FIELDS, train

IMGSZ = 128


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Tiny tensors gain nothing from a second thread, and on a busy machine its barrier waits cost minutes."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def sim64(tmp_path_factory):
    """64 training and 16 validation images from the synthetic warehouse, rendered small (320 x 180)."""
    out = tmp_path_factory.mktemp("sim64")
    write_dataset(DatasetSpec(out, 64, 16, seed=11, width=320), workers=1, progress=False)
    return out / "data.yaml"


def _config(data, out, **kw):
    base = TrainConfig(data=str(data), variant="base", scale="n", imgsz=IMGSZ, epochs=6, batch=16, nbs=16,
                       out=str(out), device="cpu", seed=3, optimizer="adamw", lr0=0.004, momentum=0.9,
                       warmup_epochs=0.5, warmup_min_iters=2, warmup_bias_lr=0.0, conf_thres=0.1,
                       augment=AugmentConfig(mosaic=0.0, hsv_h=0.0, hsv_s=0.0, hsv_v=0.0, translate=0.0,
                                             scale=0.0, fliplr=0.0))
    return replace(base, **kw)


@pytest.fixture(scope="module")
def run(sim64, tmp_path_factory):
    """One uninterrupted 6-epoch run, with its log lines."""
    out = tmp_path_factory.mktemp("run")
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logger = logging.getLogger("coldpick")
    old_level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        result = train(_config(sim64, out), show_progress=True)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)
    return result, out, [r.getMessage() for r in records]


def _fixed_batch_loss(model, data_yaml) -> float:
    """The detection loss of a model on the 64 training images, letterboxed without augmentation."""
    spec = load_data_yaml(data_yaml)
    images = ImageSet(spec.train, spec.nc, IMGSZ)
    imgs, rows = [], []
    for i in range(len(images)):
        canvas, boxes = letterbox_labels(images.image(i), images.labels[i], (IMGSZ, IMGSZ))
        imgs.append(canvas[:, :, ::-1].transpose(2, 0, 1))  # BGR HWC -> RGB CHW, as the loader
        cxcywh = np.column_stack([(boxes[:, 1] + boxes[:, 3]) / 2, (boxes[:, 2] + boxes[:, 4]) / 2,
                                  boxes[:, 3] - boxes[:, 1], boxes[:, 4] - boxes[:, 2]]) / IMGSZ
        rows.append(np.column_stack([np.full(len(boxes), i), boxes[:, :1], cxcywh]))
    x = torch.from_numpy(np.ascontiguousarray(np.stack(imgs))).float() / 255
    targets = torch.from_numpy(np.concatenate(rows)).float()
    loss_fn = DetectionLoss(model.detect.anchors.detach().clone(), spec.nc, model.spec.box_loss, IMGSZ)
    # Training mode: Detect returns the raw maps the loss takes, and BatchNorm normalises with the batch's own
    # statistics, as in training (after 24 steps the running averages are still near their initial 0 and 1).
    model.train()
    with torch.no_grad():
        loss, _ = loss_fn(model(x), targets)
    return loss.item() / len(x)


def test_64_synthetic_images_loss_goes_down(run, sim64):
    result, out, _ = run
    torch.manual_seed(3)  # the trainer seeds before it builds the model: this is the model it started from
    initial = build_model("base", "n", nc=1, names=["carton"])
    trained = load_checkpoint(result.last).model
    before, after = _fixed_batch_loss(initial, sim64), _fixed_batch_loss(trained, sim64)
    assert after < 0.95 * before, (before, after)
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    totals = [float(r["box_loss"]) + float(r["obj_loss"]) for r in rows]
    assert sum(totals[-3:]) / 3 < totals[0], totals  # the training loss of the last epochs, too


def test_outputs_describe_the_run(run):
    result, out, messages = run
    with open(out / "results.csv") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == CSV_FIELDS
        rows = list(reader)
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert all(0 <= float(r["map50_95"]) <= float(r["map50"]) <= 1 for r in rows)
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["epochs"] == 6 and summary["train_images"] == 64 and summary["val_images"] == 16
    assert json.loads((out / "config.json").read_text())["variant"] == "base"
    best, last = load_checkpoint(result.best), load_checkpoint(result.last)
    assert (best.config.variant, best.config.scale, best.config.imgsz) == ("base", "n", (IMGSZ, IMGSZ))
    assert best.extra["train_config"]["seed"] == 3 and "train_state" not in best.extra
    assert last.extra["epoch"] == 6 and last.extra["train_state"]["epoch"] == 5
    # off a terminal the progress bar logs a line per 10 % of each epoch
    assert any(m.startswith("epoch 6/6  [") and "4/4" in m for m in messages), messages


def test_stop_then_resume_gives_the_uninterrupted_weights(run, sim64, tmp_path):
    result, _, _ = run
    first = train(_config(sim64, tmp_path), show_progress=False, stop_after=2)
    assert load_checkpoint(first.last).extra["epoch"] == 2
    resumed = train(None, resume=first.last, show_progress=False)
    a, b = load_checkpoint(result.last).model.state_dict(), load_checkpoint(resumed.last).model.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6, msg=k)
    with open(tmp_path / "results.csv") as f:
        assert [int(r["epoch"]) for r in csv.DictReader(f)] == [1, 2, 3, 4, 5, 6]
    with pytest.raises(TrainError, match="already finished"):
        train(None, resume=resumed.last, show_progress=False)
    with pytest.raises(TrainError, match="not a last.pt with training state"):
        train(None, resume=resumed.best, show_progress=False)


def test_eval_runs_onnx_through_the_edge_runtime_and_prints_json(run, sim64, tmp_path):
    import subprocess
    import sys

    from edge_runtime.detector import Detector
    from export.onnx_export import export_onnx
    from train.dataset import read_image
    from train.evaluate import evaluate_model
    from train.predict import TorchPredictor

    result, _, _ = run
    onnx_path = tmp_path / "m.onnx"
    export_onnx(result.best, onnx_path)
    spec = load_data_yaml(sim64)
    img = read_image(spec.val[0])
    onnx_dets, _ = Detector(onnx_path, threads=1).detect(img, 0.001, 0.6, 300)
    torch_dets, _ = TorchPredictor(load_checkpoint(result.best).model, IMGSZ).detect(img, 0.001, 0.6, 300)
    assert len(onnx_dets) > 0 and onnx_dets.shape == torch_dets.shape
    # The same model with the same pre/post-processing: each ONNX detection has a torch twin (boxes within
    # 0.05 px, score within 1e-4). Matched as sets: an untrained model scores many boxes alike, so ties reorder.
    gap = np.abs(onnx_dets[:, None, :] - torch_dets[None, :, :])
    twin = (gap[..., :4].max(-1) < 0.05) & (gap[..., 4] < 1e-4) & (gap[..., 5] == 0)
    assert twin.any(1).mean() >= 0.95

    reports = {m: evaluate_model(m, spec, threads=1, out_dir=tmp_path / "ev", show_progress=False)
               for m in (onnx_path, result.best)}
    rep_onnx, rep_pt = reports[onnx_path], reports[result.best]
    assert (rep_onnx.kind, rep_pt.kind) == ("onnx", "pt")
    assert abs(rep_onnx.metrics.map50_95 - rep_pt.metrics.map50_95) <= 0.005
    assert rep_onnx.pr_png.read_bytes()[:4] == b"\x89PNG"

    proc = subprocess.run([sys.executable, "-m", "edge_runtime.cli", "eval", "--model", str(onnx_path), "--data",
                           str(sim64), "--threads", "1", "--json", "--out", str(tmp_path / "cli")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    for key in ("precision", "recall", "map50", "map50_95", "fn_rate", "fp_rate", "images", "latency_ms"):
        assert key in summary, key
    assert summary["images"] == 16 and summary["kind"] == "onnx"
    assert summary["map50_95"] == pytest.approx(rep_onnx.metrics.map50_95, abs=1e-9)


def test_ablation_report_measures_the_runs_it_finds(run, sim64, tmp_path):
    from train.ablation import measure, render_markdown

    _, out, _ = run
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "base").symlink_to(out)  # one variant trained; the others are reported as missing
    rows = measure(tmp_path / "runs", load_data_yaml(sim64), threads=1, rounds=3, work=tmp_path,
                   speed_imgsz=160)
    assert [r.variant for r in rows] == ["base"]
    r = rows[0]
    assert r.box_loss == "giou" and r.epochs == 6 and r.train_images == 64 and r.params > 1_000_000
    assert r.latency_ms > 0 and r.metrics["images"] == 16
    cfg = json.loads((out / "config.json").read_text())
    md = render_markdown(rows, "python -m train.ablation report --runs x", {
        "train_config": {"sim_val_seed": 1000, **cfg}, "data": "sim64", "conf": 0.25, "shipped": "card",
        "speed_imgsz": 160, "rounds": 3})
    assert "| base | giou |" in md and "GFLOPs @160" in md and "python -m train.ablation report --runs x" in md
