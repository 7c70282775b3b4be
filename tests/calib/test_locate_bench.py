"""`coldpick calib locate-bench` through the real CLI: one sim scene, the report's table and JSON."""

import json

import numpy as np

from edge_runtime.cli import main


def test_one_scene_report(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["calib", "locate-bench", "--scenes", "1", "--seed", "1001", "--methods", "box,box-coarse",
                 "--boxes", "truth,face", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "localization benchmark: 1 scenes (seeds 1001..1001)" in text
    assert "truth  box        all" in text and "face   box        1.0-1.5" in text
    assert "per frame, ms (mean / p95): rectify" in text and "1.01-1.21 cm" in text
    assert "locate CPU ms (process time, mean): box " in text and "loop = coarse for all + 1 refine" in text
    assert "truth  box        top" in text and "truth  box-coarse" in text
    report = json.loads(out.read_text())
    cpu = report["cpu_ms"]
    assert cpu["locate_box-coarse"]["mean"] < cpu["locate_box"]["mean"]  # coarse is the cheap pass
    assert cpu["locate_loop"]["per_detection"]["n"] == 1
    assert report["counts"]["scenes"] == 1 and report["counts"]["labelled"] > 3
    rows = {(e["boxes"], e["band_m"]): e for e in report["summary"] if e["method"] == "box"}
    face = rows[("face", "all")]
    assert face["located"] >= 3 and face["err3d_cm"]["mean"] < 1.0
    # The coarse-bar table pairs each box's coarse and refined result: a lower bar keeps at least as many.
    bars = {e["boxes"]: e for e in report["coarse_bars"]}
    assert set(bars) == {"truth", "face"} and "coarse bar (truth boxes" in text
    for e in bars.values():
        kept = [r["kept"] for r in e["bars"]]
        assert kept == sorted(kept, reverse=True) and kept[0] <= e["refine_ok"] <= e["boxes_paired"]
        assert all(r["kept"] + r["wasted"] <= e["boxes_paired"] for r in e["bars"])
    # Each sample's error is measured against the sim's truth: located ones have one, the others none.
    for s in report["samples"]:
        assert (s["err_world_m"] is not None and np.all(np.isfinite(s["err_world_m"]))) == s["ok"]


def test_the_loop_cost_is_timed_with_the_loops_own_narrowing():
    # As `coldpick run` sets it for a model's boxes ([stereo] narrow = "auto" in the embedded config): the
    # sim's whole-carton boxes stand for a whole-carton model's (narrowed), its front and face boxes for a
    # front-face model's (not narrowed, the box is the face already).
    from calib.locate_bench import _loop_locator
    from calib.sim_rig import sim_calibration, sim_rig
    from edge_runtime.run_cli import front_face_narrowing

    cal = sim_calibration(sim_rig("zed2i"))
    assert _loop_locator(cal, "truth", None).narrow is True
    assert _loop_locator(cal, "front", None).narrow is False and _loop_locator(cal, "face", None).narrow is False
    assert front_face_narrowing("auto", "carton") and not front_face_narrowing("auto", "front-face")
    assert front_face_narrowing("on", "front-face") and not front_face_narrowing("off", "carton")


def test_bad_arguments_are_one_line_errors(capsys):
    assert main(["calib", "locate-bench", "--scenes", "1", "--methods", "dense"]) == 2
    assert "unknown locate method 'dense'; expected one of box, sgbm, box-wide" in capsys.readouterr().err
    assert main(["calib", "locate-bench", "--scenes", "1", "--boxes", "model"]) == 2
    assert "--boxes model needs --model" in capsys.readouterr().err
    assert main(["calib", "locate-bench", "--conditions", "foggy"]) == 2
    assert "unknown conditions preset 'foggy'" in capsys.readouterr().err
