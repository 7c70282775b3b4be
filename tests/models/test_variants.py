"""The variant family: the paper's parameter counts, yolov5 state-dict names, forward shapes."""

import json

import pytest
import torch

from models.profile import count_params, profile
from models.variants import SCALES, VARIANTS, model_spec
from models.yolo import build_model

# Table 2 of the paper wherever a configuration reproduces it (docs/model_variants.md), nc = 1.
PAPER_COUNTS = {
    ("base", "s"): 7_022_326,
    ("ca", "s"): 7_059_694,
    ("ghost", "s"): 5_810_006,
    ("alphadiou", "s6"): 12_322_312,
}
# The rest of the family, pinned so that an accidental architecture change shows up.
OTHER_COUNTS = {
    ("base", "n"): 1_765_270, ("base", "s6"): 12_322_312,
    ("ca", "n"): 1_777_846, ("ca", "s6"): 12_374_308,
    ("ghost", "n"): 1_467_590, ("ghost", "s6"): 9_641_640,
    ("alphadiou", "n"): 1_765_270, ("alphadiou", "s"): 7_022_326,
    ("all", "n"): 1_480_166, ("all", "s"): 5_847_374, ("all", "s6"): 9_693_636,
}


def meta_model(variant, scale, nc=1):
    with torch.device("meta"):
        return build_model(variant, scale, nc=nc)


@pytest.mark.parametrize(("variant", "scale"), sorted(PAPER_COUNTS))
def test_paper_table2_counts(variant, scale):
    assert count_params(meta_model(variant, scale)) == PAPER_COUNTS[(variant, scale)]


@pytest.mark.parametrize(("variant", "scale"), sorted(OTHER_COUNTS))
def test_family_counts_are_pinned(variant, scale):
    assert count_params(meta_model(variant, scale)) == OTHER_COUNTS[(variant, scale)]


def test_yolov5s_with_80_classes_is_the_published_7235389():
    assert count_params(meta_model("base", "s", nc=80)) == 7_235_389


def test_box_loss_travels_in_the_spec():
    assert {v: model_spec(v, "s").box_loss for v in VARIANTS} == {
        "base": "giou", "ca": "giou", "ghost": "giou", "alphadiou": "alphadiou", "all": "alphadiou",
    }


def test_state_dict_keys_are_yolov5s():
    keys = list(meta_model("base", "s").state_dict())
    assert len(keys) == 349
    assert keys[0] == "model.0.conv.weight"
    assert "model.2.m.0.cv1.bn.running_var" in keys
    assert keys[-7:] == ["model.24.anchors"] + [f"model.24.m.{i}.{p}" for i in range(3) for p in ("weight", "bias")]


def test_ghost_keeps_stem_conv_and_c3_blocks():
    model = meta_model("ghost", "s")
    kinds = [type(m).__name__ for m in model.model]
    assert kinds[0] == "Conv" and kinds.count("Conv") == 1
    assert kinds.count("GhostConv") == 8 and kinds.count("C3") == 8 and "C3Ghost" not in kinds


def test_coordatt_follows_each_backbone_c3():
    kinds = [type(m).__name__ for m in meta_model("ca", "s").model]
    assert kinds[:14] == ["Conv", "Conv", "C3", "CoordAtt", "Conv", "C3", "CoordAtt", "Conv", "C3", "CoordAtt",
                          "Conv", "C3", "CoordAtt", "SPPF"]
    kinds6 = [type(m).__name__ for m in meta_model("ca", "s6").model]
    assert kinds6.count("CoordAtt") == 5


def test_gflops_are_positive_and_ordered():
    base, ghost = profile("base", "s"), profile("ghost", "s")
    assert 15.0 < base.gflops_640 < 16.5 and ghost.gflops_640 < base.gflops_640


@pytest.mark.parametrize("variant", VARIANTS)
def test_train_and_eval_forward_shapes(variant):
    model = build_model(variant, "n", nc=2, names=["carton", "pallet"])
    x = torch.rand(2, 3, 96, 128)
    raw = model.train()(x)
    assert [tuple(r.shape) for r in raw] == [(2, 3, 12, 16, 7), (2, 3, 6, 8, 7), (2, 3, 3, 4, 7)]
    with torch.no_grad():
        pred = model.eval()(x)
        assert pred.shape == (2, 3 * (12 * 16 + 6 * 8 + 3 * 4), 7)
        assert torch.equal(model.detect.decode(model.forward_raw(x)), pred)
    assert model.stride.tolist() == [8.0, 16.0, 32.0]


def test_p6_has_four_levels_and_stride_64():
    model = build_model("base", "s6").eval()
    with torch.no_grad():
        raw = model.forward_raw(torch.rand(1, 3, 128, 128))
    assert [r.shape[2] for r in raw] == [16, 8, 4, 2]
    assert model.stride.tolist() == [8.0, 16.0, 32.0, 64.0]


def test_decode_puts_boxes_in_input_pixels():
    model = build_model("base", "n").eval()
    with torch.no_grad():
        pred = model(torch.rand(1, 3, 64, 96))[0]
    # centres can sit half a cell outside the image at most (xy = (2 sigmoid - 0.5 + cell) * stride)
    assert pred[:, 0].min() > -16 and pred[:, 0].max() < 96 + 16
    assert pred[:, 1].min() > -16 and pred[:, 1].max() < 64 + 16
    assert (pred[:, 4:] >= 0).all() and (pred[:, 4:] <= 1).all()


def test_unknown_names_are_refused():
    with pytest.raises(ValueError, match="unknown variant"):
        model_spec("tiny", "s")
    with pytest.raises(ValueError, match="unknown scale"):
        model_spec("base", "m")
    assert set(SCALES) == {"n", "s", "s6"}


def test_models_json_shows_every_count_and_the_paper_comparison(capsys):
    from edge_runtime.cli import main

    assert main(["models", "--json"]) == 0
    rows = {(r["variant"], r["scale"]): r for r in json.loads(capsys.readouterr().out)}
    assert set(rows) == {(v, s) for v in VARIANTS for s in SCALES}
    assert all({"variant", "scale", "nc", "params", "gflops_640"} <= set(r) and r["nc"] == 1 for r in rows.values())
    assert {k: r["params"] for k, r in rows.items()} == {**PAPER_COUNTS, **OTHER_COUNTS}
    assert {k for k, r in rows.items() if r["paper_match"]} == set(PAPER_COUNTS)
    assert rows[("all", "s")]["paper_params"] == 10_714_896 and rows[("all", "s")]["paper_match"] is False
    assert rows[("base", "n")]["paper_params"] is None


def test_models_table_and_nc_option(capsys):
    from edge_runtime.cli import main

    assert main(["models"]) == 0
    table = capsys.readouterr().out
    assert "row 4: 12,322,312 (exact)" in table and "row 5: 10,714,896 (differs by" in table
    assert main(["models", "--json", "--nc", "80"]) == 0
    rows = {(r["variant"], r["scale"]): r for r in json.loads(capsys.readouterr().out)}
    assert rows[("base", "s")]["params"] == 7_235_389 and rows[("base", "s")]["paper_params"] is None
    assert main(["models", "--nc", "0"]) == 2
    assert "--nc must be >= 1" in capsys.readouterr().err


@pytest.mark.parametrize(("scale", "published"), [("n", 4.5), ("s", 16.5), ("s6", 16.8)])
def test_gflops_match_yolov5s_published_figures_for_80_classes(scale, published):
    # yolov5's README lists YOLOv5n/s/s6 at 4.5/16.5/16.8 GFLOPs (640); its thop count adds BatchNorm, ~0.4 %.
    assert profile("base", scale, nc=80).gflops_640 == pytest.approx(published, abs=0.1)
