"""coldpick export on real checkpoints: every variant at n and s, parity, metadata, INT8, and loud failures."""

import hashlib
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parents[1] / "models"))
from bn_fixture import randomize_batchnorm  # noqa: E402
from yolov5_fixture import write_yolov5_checkpoint  # noqa: E402

import export.int8 as int8_module  # noqa: E402
import export.onnx_export as onnx_export  # noqa: E402
from edge_runtime.cli import main as coldpick  # noqa: E402
from edge_runtime.detector import OUTPUT_LAYOUT, Detector, ModelMeta  # noqa: E402
from export.errors import ExportError, Int8AgreementError, ParityError  # noqa: E402
from export.onnx_export import check_parity, export_onnx  # noqa: E402
from models.checkpoint import save_checkpoint  # noqa: E402
from models.yolo import build_model  # noqa: E402

IMGSZ_HW = (128, 160)
LOG_LINE = re.compile(r"^\d\d:\d\d:\d\d [DIW] coldpick[.\w]*: ")
N_ANCHORS = 3 * (16 * 20 + 8 * 10 + 4 * 5)  # 3 anchors at strides 8, 16, 32 on 128x160


def _weights(root: Path, variant: str, scale: str, name: str | None = None, nc: int = 1) -> Path:
    torch.manual_seed(0)
    model = randomize_batchnorm(build_model(variant, scale, nc=nc))
    return save_checkpoint(root / (name or f"{variant}-{scale}.pt"), model, imgsz=IMGSZ_HW, data="unit-test",
                           extra={"epoch": 3, "metrics": {"map50": 0.5}})


@pytest.fixture(scope="module")
def base_n(tmp_path_factory) -> Path:
    return _weights(tmp_path_factory.mktemp("w"), "base", "n")


def _no_leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if p.name.startswith(".") or p.suffix in (".part", ".int8")]


@pytest.mark.parametrize("scale", ["n", "s"])
@pytest.mark.parametrize("variant", ["base", "ca", "ghost", "alphadiou", "all"])
def test_every_variant_exports_with_parity_and_metadata(tmp_path, variant, scale):
    weights = _weights(tmp_path, variant, scale)
    report = export_onnx(weights, tmp_path / "m.onnx")
    assert report.imgsz_hw == IMGSZ_HW  # from the checkpoint
    assert report.parity.max_box_px <= onnx_export.PARITY_BOX_PX and report.parity.max_score <= onnx_export.PARITY_SCORE
    assert report.parity.inputs == 3
    proto = onnx.load(str(report.out))
    onnx.checker.check_model(proto, full_check=True)
    assert not any(n.op_type == "BatchNormalization" for n in proto.graph.node), "BatchNorm not fused"
    props = {p.key: p.value for p in proto.metadata_props}
    assert props["variant"] == variant and props["scale"] == scale and props["stride"] == "32"
    assert props["names"] == "{0: 'carton'}" and json.loads(props["imgsz"]) == list(IMGSZ_HW)
    assert props["output_layout"] == OUTPUT_LAYOUT and json.loads(props["letterbox_color"]) == [114, 114, 114]
    assert props["source_sha256"] == hashlib.sha256(weights.read_bytes()).hexdigest()
    assert props["coldpick_version"] and props["dataset"] == "unit-test" and props["precision"] == "fp32"
    assert json.loads(props["strides"]) == [8, 16, 32] and len(json.loads(props["anchors_px"])) == 3
    assert props["box_loss"] == ("alphadiou" if variant in ("alphadiou", "all") else "giou")
    assert json.loads(props["training"]) == {"epoch": 3, "metrics": {"map50": 0.5}}
    assert float(props["parity_max_box_px"]) == pytest.approx(report.parity.max_box_px, rel=1e-3)
    det = Detector(report.out, threads=1)  # the runtime's own loader
    assert det.session.get_outputs()[0].shape == [1, N_ANCHORS, 6]
    assert det.meta.variant == variant and det.meta.imgsz_hw == IMGSZ_HW
    assert not _no_leftovers(tmp_path)


def test_rectangular_640x384_and_p6(tmp_path, base_n):
    out = export_onnx(base_n, tmp_path / "wide.onnx", imgsz=(384, 640)).out
    sess = Detector(out, threads=1).session
    assert sess.get_inputs()[0].shape == [1, 3, 384, 640]
    assert sess.get_outputs()[0].shape == [1, 3 * (48 * 80 + 24 * 40 + 12 * 20), 6]
    s6 = _weights(tmp_path, "base", "s6")
    meta = ModelMeta.from_onnx(export_onnx(s6, tmp_path / "p6.onnx", imgsz=(128, 128)).out)
    assert meta.stride == 64 and json.loads(meta.extra["strides"]) == [8, 16, 32, 64]
    with pytest.raises(ExportError, match="multiple of the model's stride 64"):
        export_onnx(s6, tmp_path / "bad.onnx", imgsz=(160, 160))


def test_output_layout_is_yolov5s_xywh_obj_cls(tmp_path, base_n):
    """Decoded boxes in input pixels and sigmoided scores, (1, N, 5+nc), in the order Detect.decode makes them."""
    out = export_onnx(base_n, tmp_path / "m.onnx").out
    blob = np.random.default_rng(3).random((1, 3, *IMGSZ_HW), dtype=np.float32)
    got = Detector(out, threads=1).infer(blob)
    assert got.shape == (1, N_ANCHORS, 6)
    assert (got[..., 4:] >= 0).all() and (got[..., 4:] <= 1).all()
    assert (got[..., 2:4] > 0).all() and abs(got[0, :, 0].mean() - IMGSZ_HW[1] / 2) < 16


def test_a_failed_parity_check_is_an_error_and_leaves_no_file(tmp_path, base_n, monkeypatch):
    out = tmp_path / "m.onnx"
    out.write_bytes(b"the previous model")
    monkeypatch.setattr(onnx_export, "PARITY_SCORE", 0.0)  # real comparison, impossible bound
    monkeypatch.setattr(onnx_export, "PARITY_BOX_PX", 0.0)
    with pytest.raises(ParityError, match="ONNX Runtime disagrees with PyTorch"):
        export_onnx(base_n, out)
    assert out.read_bytes() == b"the previous model" and not _no_leftovers(tmp_path)


def test_parity_catches_a_graph_that_is_not_the_model(tmp_path, base_n):
    out = export_onnx(base_n, tmp_path / "m.onnx").out
    torch.manual_seed(1)
    other = randomize_batchnorm(build_model("base", "n"), seed=1)
    with pytest.raises(ParityError):
        check_parity(other, out, IMGSZ_HW, dynamic=False, stride=32)


def test_int8_quantizes_all_but_the_detect_head_within_the_bound(tmp_path, base_n):
    report = export_onnx(base_n, tmp_path / "q.onnx", int8=True, calib="synthetic:4")
    q = report.int8
    assert q.images == 4 and q.box_mae_px <= q.box_bound_px and q.score_mae <= q.score_bound
    proto = onnx.load(str(report.out))
    ops = [n.op_type for n in proto.graph.node]
    assert ops.count("QuantizeLinear") > 50 and ops.count("DequantizeLinear") > 50
    head = [n for n in proto.graph.node if n.name.startswith("/model.24/")]
    assert head and not any(n.op_type in ("QuantizeLinear", "DequantizeLinear") for n in head)
    head_convs = [n for n in head if n.op_type == "Conv"]
    inits = {i.name for i in proto.graph.initializer}
    assert len(head_convs) == 3 and all(n.input[1] in inits for n in head_convs), "head weights are not FP32"
    per_channel = [n for n in proto.graph.node if n.op_type == "DequantizeLinear" and len(n.input) == 3
                   and any(a.name == "axis" for a in n.attribute)]
    assert per_channel, "weights are not quantized per channel"
    meta = ModelMeta.from_onnx(report.out)
    assert meta.precision == "int8" and float(meta.extra["int8_box_mae_px"]) == pytest.approx(q.box_mae_px, abs=1e-3)
    assert Detector(report.out, threads=1).detect(np.zeros((90, 160, 3), np.uint8))[0].shape[1] == 6
    assert not _no_leftovers(tmp_path)


def test_int8_beyond_the_bound_is_refused_and_not_written(tmp_path, base_n, monkeypatch):
    monkeypatch.setattr(int8_module, "INT8_BOX_BOUND_PX", 0.0)
    with pytest.raises(Int8AgreementError, match="strays from FP32.*not written"):
        export_onnx(base_n, tmp_path / "q.onnx", int8=True, calib="synthetic:2")
    assert not (tmp_path / "q.onnx").exists() and not _no_leftovers(tmp_path)


def test_bad_options_are_refused_before_any_work(tmp_path, base_n):
    cases = [
        (dict(int8=True), "--int8 needs --calib"),
        (dict(int8=True, calib="synthetic:2", opset=12), "opset >= 13"),
        (dict(opset=9), "too old"),
        (dict(opset=99), "this torch exports at most opset 20"),  # was: 582 lines of Torch IR, then an error
        (dict(imgsz=(100, 160)), "multiple of the model's stride 32"),
        (dict(int8=True, calib=str(tmp_path / "nothing-here")), "no images found"),
    ]
    for kwargs, message in cases:
        with pytest.raises(ExportError, match=message):
            export_onnx(base_n, tmp_path / "x.onnx", **kwargs)
    assert not (tmp_path / "x.onnx").exists()


def test_yolov5_repository_checkpoint_exports_and_bare_file_runs(tmp_path):
    model = randomize_batchnorm(build_model("ghost", "n"))
    y5 = write_yolov5_checkpoint(model, tmp_path)
    rich = export_onnx(y5, tmp_path / "y5.onnx", imgsz=(128, 128))
    meta = ModelMeta.from_onnx(rich.out)
    assert meta.variant == "ghost" and meta.extra["source_format"] == "yolov5" and meta.dataset == "yolov5:cartons"
    bare = export_onnx(y5, tmp_path / "bare.onnx", imgsz=(128, 128), bare=True)
    assert {p.key for p in onnx.load(str(bare.out)).metadata_props} == {"stride", "names"}
    det = Detector(bare.out, threads=1)
    assert det.meta.bare and det.meta.imgsz_hw == (128, 128) and det.meta.names == ("carton",)


def _cli(argv, capsys) -> tuple[int, str]:
    code = coldpick(["export", *argv])
    return code, capsys.readouterr().err


def test_cli_reports_the_parity_figure_and_writes_json(tmp_path, base_n, capsys):
    assert coldpick(["export", "--weights", str(base_n), "--out", str(tmp_path / "m.onnx"), "--imgsz", "64", "96",
                     "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["imgsz"] == [64, 96] and summary["parity_max_box_px"] <= summary["parity_tolerance"]["box_px"]


def test_cli_bad_input_is_one_line_exit_2(tmp_path, base_n, capsys):
    truncated = tmp_path / "cut.pt"
    truncated.write_bytes(base_n.read_bytes()[: base_n.stat().st_size // 3])
    text = tmp_path / "notes.pt"
    text.write_text("not weights\n")
    out = str(tmp_path / "o.onnx")
    cases = [
        (["--weights", str(tmp_path / "missing.pt")], "no such weights file"),
        (["--weights", str(text)], "wrong format, not a PyTorch checkpoint"),
        (["--weights", str(base_n), "--nc", "3"], "nc mismatch, the weights have nc=1, not 3"),
        (["--weights", str(base_n), "--variant", "ghost"], "variant mismatch, the weights are base, not ghost"),
        (["--weights", str(truncated)], "truncated or corrupt"),
        (["--weights", str(base_n), "--imgsz", "100"], "multiple of the model's stride"),
    ]
    for argv, message in cases:
        code, err = _cli([*argv, "--out", out], capsys)
        assert code == 2, (argv, err)
        *logs, last = err.strip().splitlines()  # logs: what was loaded, when it got that far
        assert last.startswith("coldpick export: error: ") and message in last, err
        assert all(LOG_LINE.match(line) for line in logs) and "Traceback" not in err, err
    assert not Path(out).exists()


def test_console_script_prints_no_traceback(tmp_path):
    exe = Path(sys.executable).with_name("coldpick")
    proc = subprocess.run([str(exe), "export", "--weights", str(tmp_path / "w.onnx"), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"coldpick export: error: {tmp_path / 'w.onnx'}: no such weights file"]
