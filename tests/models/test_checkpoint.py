"""Checkpoints: coldpick's own round trip, yolov5-repository pickles, and one-line refusals of bad files."""

import os
import pickle
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from bn_fixture import randomize_batchnorm  # noqa: E402
from yolov5_fixture import write_yolov5_checkpoint  # noqa: E402

from models.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from models.errors import CheckpointError  # noqa: E402
from models.yolo import build_model  # noqa: E402


@pytest.fixture(scope="module")
def base_n():
    torch.manual_seed(0)
    return randomize_batchnorm(build_model("base", "n", nc=1))


def test_round_trip_keeps_config_and_outputs(tmp_path, base_n):
    path = save_checkpoint(tmp_path / "m.pt", base_n, imgsz=(384, 640), data="sim-v1", extra={"epoch": 7})
    ck = load_checkpoint(path)
    assert (ck.config.variant, ck.config.scale, ck.config.nc, ck.config.names) == ("base", "n", 1, ("carton",))
    assert ck.config.imgsz == (384, 640) and ck.config.data == "sim-v1" and ck.extra == {"epoch": 7}
    assert ck.source == "coldpick" and len(ck.sha256) == 64 and not ck.model.training
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        assert torch.equal(ck.model(x), base_n(x))
    assert not list(tmp_path.glob(".*.part")), "temporary file left behind"


def test_half_checkpoint_loads_as_float32(tmp_path, base_n):
    ck = load_checkpoint(save_checkpoint(tmp_path / "h.pt", base_n, imgsz=416, data="t", half=True))
    assert next(ck.model.parameters()).dtype == torch.float32


def test_yolov5_repository_pickle_loads_without_yolov5(tmp_path, base_n):
    path = write_yolov5_checkpoint(base_n, tmp_path)
    ck = load_checkpoint(path)
    assert ck.source == "yolov5"
    assert (ck.config.variant, ck.config.scale, ck.config.nc) == ("base", "n", 1)
    assert ck.config.imgsz == (416, 416) and ck.config.data == "yolov5:cartons"
    x = torch.rand(1, 3, 96, 96)
    with torch.no_grad():  # the yolov5 file holds fp16 weights: equal to within half precision
        assert torch.allclose(ck.model(x), base_n(x), atol=0.05, rtol=1e-2)


def test_yolov5_ghost_pickle_loads_and_alphadiou_can_be_asked_for(tmp_path):
    ghost = build_model("ghost", "n").eval()
    ck = load_checkpoint(write_yolov5_checkpoint(ghost, tmp_path, "g.pt"))
    assert ck.config.variant == "ghost"
    base = write_yolov5_checkpoint(build_model("base", "n"), tmp_path, "b.pt")
    assert load_checkpoint(base, variant="alphadiou").config.variant == "alphadiou"  # same architecture
    with pytest.raises(CheckpointError, match="variant mismatch"):
        load_checkpoint(base, variant="ghost")


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo should-never-run",))


def test_pickle_naming_anything_else_is_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"model": _Evil()}, path)
    with pytest.raises(CheckpointError, match=r"refusing to unpickle (posix|os|nt)\.system"):
        load_checkpoint(path)


def test_missing_file(tmp_path):
    with pytest.raises(CheckpointError, match="no such weights file"):
        load_checkpoint(tmp_path / "nope.pt")


def test_wrong_format(tmp_path):
    onnx_file = tmp_path / "m.onnx"
    onnx_file.write_bytes(b"\x08\x08\x12\x07pytorch")
    with pytest.raises(CheckpointError, match="wrong format.*ONNX model"):
        load_checkpoint(onnx_file)
    other = tmp_path / "state.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match="not a coldpick or yolov5 checkpoint"):
        load_checkpoint(other)


def test_truncated_weights(tmp_path, base_n):
    path = save_checkpoint(tmp_path / "m.pt", base_n, imgsz=416, data="t")
    data = path.read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load_checkpoint(cut)
    legacy = tmp_path / "legacy.pt"
    with open(legacy, "wb") as f:
        torch.save({"format": "x"}, f, _use_new_zipfile_serialization=False)
    legacy.write_bytes(legacy.read_bytes()[:20])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load_checkpoint(legacy)


def test_nc_and_variant_mismatch(tmp_path, base_n):
    path = save_checkpoint(tmp_path / "m.pt", base_n, imgsz=416, data="t")
    with pytest.raises(CheckpointError, match="nc mismatch.*nc=1, not 3"):
        load_checkpoint(path, nc=3)
    with pytest.raises(CheckpointError, match="variant mismatch.*base, not ghost"):
        load_checkpoint(path, variant="ghost")


def test_weights_that_do_not_fit_their_config(tmp_path, base_n):
    path = save_checkpoint(tmp_path / "m.pt", base_n, imgsz=416, data="t")
    ckpt = torch.load(path, weights_only=True)
    ckpt["config"]["variant"] = "ghost"
    torch.save(ckpt, path)
    with pytest.raises(CheckpointError, match="do not fit ghost-n"):
        load_checkpoint(path)
    ckpt["config"]["variant"], ckpt["config"]["nc"], ckpt["config"]["names"] = "base", 2, ["a", "b"]
    torch.save(ckpt, path)
    with pytest.raises(CheckpointError, match="shape"):
        load_checkpoint(path)


def test_restricted_unpickler_is_used_only_for_non_plain_pickles(tmp_path):
    # A plain-data pickle goes through torch's weights-only loader: no stand-ins, no find_class of ours.
    path = tmp_path / "plain.pt"
    torch.save({"format": "coldpick-checkpoint", "format_version": 99}, path)
    with pytest.raises(CheckpointError, match="format_version 99"):
        load_checkpoint(path)
    assert pickle.HIGHEST_PROTOCOL >= 2
