"""Detector and ModelMeta on real ONNX files exported here (coldpick metadata and yolov5's bare form)."""

import cv2
import numpy as np
import onnx
import pytest
import torch

from edge_runtime.detector import OUTPUT_LAYOUT, Detector, ModelMeta
from edge_runtime.letterbox import letterbox, to_blob
from edge_runtime.model_files import ModelFileError, default_model_path, shipped_model_path
from edge_runtime.nms import non_max_suppression
from export.onnx_export import export_onnx
from models.checkpoint import save_checkpoint
from models.yolo import build_model


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("det")
    torch.manual_seed(0)
    weights = save_checkpoint(root / "w.pt", build_model("all", "n"), imgsz=128, data="unit-test")
    return {
        "rich": export_onnx(weights, root / "rich.onnx", imgsz=(128, 160)).out,
        "bare": export_onnx(weights, root / "bare.onnx", imgsz=(128, 128), bare=True).out,
        "weights": weights,
        "root": root,
    }


def _frame(h=360, w=640, seed=0):
    return np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)


def test_meta_reads_everything_the_exporter_wrote(exported):
    meta = ModelMeta.from_onnx(exported["rich"])
    assert (meta.variant, meta.scale, meta.names, meta.imgsz_hw) == ("all", "n", ("carton",), (128, 160))
    assert meta.stride == 32 and meta.letterbox_color == (114, 114, 114) and meta.output_layout == OUTPUT_LAYOUT
    assert meta.dataset == "unit-test" and len(meta.source_sha256) == 64 and meta.coldpick_version
    assert meta.precision == "fp32" and not meta.bare and not meta.dynamic
    assert float(meta.extra["parity_max_box_px"]) <= 0.01


def test_bare_yolov5_file_falls_back_to_yolov5_defaults(exported):
    props = {p.key: p.value for p in onnx.load(str(exported["bare"])).metadata_props}
    assert props == {"stride": "32", "names": "{0: 'carton'}"}  # what yolov5's export writes
    meta = ModelMeta.from_onnx(exported["bare"])
    assert meta.bare and meta.imgsz_hw == (128, 128) and meta.letterbox_color == (114, 114, 114)
    assert meta.names == ("carton",) and meta.variant == "unknown"
    dets, _ = Detector(exported["bare"], threads=1).detect(_frame(), conf_thres=1e-4)
    assert dets.ndim == 2 and dets.shape[1] == 6


def test_detect_equals_the_pipeline_by_hand_in_source_pixels(exported):
    det = Detector(exported["rich"], threads=1)
    frame = _frame()
    dets, timing = det.detect(frame, conf_thres=1e-3, iou_thres=0.45, max_det=1000)
    padded, lb = letterbox(frame, (128, 160))
    raw = det.session.run(None, {"images": to_blob(padded)})[0]
    want = lb.boxes_to_source(non_max_suppression(raw, 1e-3, 0.45, max_det=1000)[0])
    assert len(dets) > 0
    np.testing.assert_allclose(dets, want, atol=1e-4)
    assert (dets[:, [0, 2]] >= 0).all() and (dets[:, [0, 2]] <= 640).all()
    assert (dets[:, [1, 3]] >= 0).all() and (dets[:, [1, 3]] <= 360).all()
    assert min(timing.letterbox_ms, timing.infer_ms, timing.nms_ms) >= 0 and timing.candidates >= len(dets)
    assert not timing.truncated


def test_truncation_shows_in_the_timing_record(exported):
    det = Detector(exported["rich"], threads=1)
    dets, timing = det.detect(_frame(), conf_thres=1e-6, iou_thres=0.99, max_det=3)
    assert len(dets) == 3 and timing.truncated and det.nms_stats.truncated_max_det == 1


def test_dynamic_model_uses_640_default_when_bare_and_metadata_size_when_not(exported):
    dyn = export_onnx(exported["weights"], exported["root"] / "dyn.onnx", imgsz=128, dynamic=True).out
    meta = ModelMeta.from_onnx(dyn)
    assert meta.dynamic and meta.imgsz_hw == (128, 128)
    dets, _ = Detector(dyn, threads=1).detect(_frame(), conf_thres=1e-4)
    assert dets.shape[1] == 6


def test_missing_and_wrong_files_are_one_line_errors(tmp_path):
    with pytest.raises(ModelFileError, match="no such model file"):
        Detector(tmp_path / "none.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not a protobuf" * 10)
    with pytest.raises(ModelFileError, match="cannot load it as a model"):
        Detector(junk)


def test_metadata_that_contradicts_the_graph_is_refused(exported, tmp_path):
    proto = onnx.load(str(exported["rich"]))
    for p in proto.metadata_props:
        if p.key == "names":
            p.value = "{0: 'carton', 1: 'pallet'}"
    bad = tmp_path / "bad.onnx"
    onnx.save(proto, str(bad))
    with pytest.raises(ModelFileError, match="6 values per box but metadata names 2 classes"):
        ModelMeta.from_onnx(bad)
    for p in proto.metadata_props:
        if p.key == "names":
            p.value = "__import__('os').system('true')"
    onnx.save(proto, str(bad))
    with pytest.raises(ModelFileError, match="not a list or dict literal"):
        ModelMeta.from_onnx(bad)


def test_default_model_path_says_how_to_get_one():
    if shipped_model_path().is_file():
        assert default_model_path() == shipped_model_path()
    else:
        with pytest.raises(ModelFileError, match="coldpick export"):
            default_model_path()


def test_truncated_or_foreign_onnx_is_refused_in_one_line(exported, tmp_path):
    data = exported["rich"].read_bytes()
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="cannot load it as a model"):
        Detector(cut)
    # A valid ONNX that is not a detector: one (1, 3, 8, 8) input, an (1, 10) output.
    graph = onnx.helper.make_graph(
        [onnx.helper.make_node("ReduceMean", ["images"], ["logits"], axes=[2, 3], keepdims=0)], "classifier",
        [onnx.helper.make_tensor_value_info("images", onnx.TensorProto.FLOAT, [1, 3, 8, 8])],
        [onnx.helper.make_tensor_value_info("logits", onnx.TensorProto.FLOAT, [1, 3])],
    )
    foreign = tmp_path / "classifier.onnx"
    onnx.save(onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", 17)]), str(foreign))
    with pytest.raises(ModelFileError, match=r"output shape \[1, 3\], expected \(1, N, 5\+nc\)"):
        Detector(foreign)


def test_a_newer_metadata_format_or_layout_is_refused(exported, tmp_path):
    for key, value, message in [("coldpick_format", "2", "metadata format 2"),
                                ("output_layout", "yolov8:(1,4+nc,N)", "this runtime decodes")]:
        proto = onnx.load(str(exported["rich"]))
        next(p for p in proto.metadata_props if p.key == key).value = value
        bad = tmp_path / f"{key}.onnx"
        onnx.save(proto, str(bad))
        with pytest.raises(ModelFileError, match=message):
            Detector(bad)


def test_what_the_boxes_are_follows_the_training_data_and_is_checked(exported, tmp_path):
    """A model trained on front-face sim labels says so (`boxes`); others and bare yolov5 files box cartons."""
    assert ModelMeta.from_onnx(exported["rich"]).boxes == "carton"  # data "unit-test"
    assert ModelMeta.from_onnx(exported["bare"]).boxes == "carton"
    torch.manual_seed(0)
    weights = save_checkpoint(tmp_path / "f.pt", build_model("all", "n"), imgsz=128,
                              data="coldpick-sim-s3-1800+100-1280x720-front")
    front = export_onnx(weights, tmp_path / "front.onnx", imgsz=(128, 160)).out
    assert ModelMeta.from_onnx(front).boxes == "front-face"
    proto = onnx.load(str(front))
    next(p for p in proto.metadata_props if p.key == "boxes").value = "faces"
    onnx.save(proto, str(tmp_path / "bad.onnx"))
    with pytest.raises(ModelFileError, match="metadata boxes 'faces', expected one of front-face, carton"):
        Detector(tmp_path / "bad.onnx")


def test_the_loop_narrows_boxes_to_the_front_face_only_for_models_that_box_whole_cartons(exported, tmp_path):
    from edge_runtime.config import load_config
    from edge_runtime.run_cli import build_perception

    torch.manual_seed(0)
    weights = save_checkpoint(tmp_path / "f.pt", build_model("all", "n"), imgsz=128, data="sim-x-front")
    front = export_onnx(weights, tmp_path / "front.onnx", imgsz=(128, 160)).out
    for model, setting, narrow in [(front, "auto", False), (exported["rich"], "auto", True), (front, "on", True),
                                   (exported["rich"], "off", False)]:
        config = load_config(None, {"model.path": str(model), "stereo.narrow": setting})
        assert build_perception(config).locator.narrow is narrow, (model.name, setting)


def test_an_image_resized_already_is_taken_as_is_and_its_boxes_map_to_the_source(exported):
    """The loop's left eye rectified at the detector's scale (rectify_small): detect(small, source_hw) is
    detect(full) when small is what the letterbox would have made of full."""
    det = Detector(exported["rich"], threads=1)
    full = _frame(720, 1280, seed=3)
    small_hw = det.resized_hw((720, 1280))
    assert small_hw == (90, 160)  # 16:9 into 128x160: the width fills it
    small = cv2.resize(full, small_hw[::-1], interpolation=cv2.INTER_LINEAR)
    want, _ = det.detect(full, conf_thres=1e-3)
    got, timing = det.detect(small, conf_thres=1e-3, source_hw=(720, 1280))
    assert len(want) > 0
    np.testing.assert_array_equal(got, want)
    with pytest.raises(ValueError, match=r"a pre-resized image of a 1280x720 source must be 160x90, got 150x90"):
        det.detect(small[:, :150], source_hw=(720, 1280))


def test_session_runs_on_the_asked_threads_and_stops_spinning_between_runs(exported):
    so = Detector(exported["rich"], threads=2).session.get_session_options()
    assert so.intra_op_num_threads == 2 and so.inter_op_num_threads == 1
    # left spinning after run(), the pool's worker holds the second core through the frame's post-processing
    assert so.get_session_config_entry("session.force_spinning_stop") == "1"
