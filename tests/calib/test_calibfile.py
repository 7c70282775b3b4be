"""The calibration file: round trip, and clear refusals of a wrong image size, a missing key, an unknown version."""

import json

import numpy as np
import pytest

from calib.calibfile import DEFAULT_SIM_CALIB, from_json_dict, load, load_or_default
from calib.errors import CalibrationError
from calib.sim_rig import sim_calibration
from edge_runtime.errors import ColdpickError


@pytest.fixture()
def saved(tmp_path):
    path = tmp_path / "calib.json"
    sim_calibration().save(path)
    return path


def _edit(path, change):
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))
    return path


def test_round_trip_keeps_every_array(saved):
    original = sim_calibration()
    back = load(saved, expect_image_size=(1280, 720))
    for name in ("K1", "D1", "K2", "D2", "R", "T_m", "T_world_cam"):
        np.testing.assert_array_equal(getattr(back, name), getattr(original, name))
    for name in ("R1", "R2", "P1", "P2", "Q"):
        np.testing.assert_array_equal(getattr(back.rect, name), getattr(original.rect, name))
    assert back.image_size == (1280, 720) and back.version == 1
    assert back.baseline_m == pytest.approx(0.120)


def test_shipped_default_is_the_sim_rig():
    cal = load_or_default("")
    assert DEFAULT_SIM_CALIB.exists()
    np.testing.assert_allclose(cal.K1, sim_calibration().K1)
    np.testing.assert_allclose(cal.T_world_cam, sim_calibration().T_world_cam)


def test_wrong_image_size_is_refused(saved):
    with pytest.raises(CalibrationError, match=r"1280x720 images, but the images are 1920x1080"):
        load(saved, expect_image_size=(1920, 1080))


def test_missing_key_is_named(saved):
    _edit(saved, lambda d: d["rectification"].pop("Q"))
    with pytest.raises(CalibrationError, match=r"missing key 'rectification.Q'"):
        load(saved)


def test_missing_section_is_named(saved):
    _edit(saved, lambda d: d.pop("right"))
    with pytest.raises(CalibrationError, match=r"missing key 'right.K' \(no 'right' in the top level\)"):
        load(saved)


def test_unknown_version_is_refused(saved):
    _edit(saved, lambda d: d.update(version=7))
    with pytest.raises(CalibrationError, match=r"unknown calibration format version 7.*reads version\(s\) 1"):
        load(saved)


def test_bad_shape_and_not_a_rotation(saved):
    _edit(saved, lambda d: d["stereo"].update(R=[[1, 0], [0, 1]]))
    with pytest.raises(CalibrationError, match=r"'stereo.R' must have shape \(3, 3\), got \(2, 2\)"):
        load(saved)
    _edit(saved, lambda d: d["stereo"].update(R=[[2, 0, 0], [0, 1, 0], [0, 0, 1]]))
    with pytest.raises(CalibrationError, match=r"'stereo.R' is not a rotation"):
        load(saved)


def test_baseline_in_millimetres_is_caught(saved):
    _edit(saved, lambda d: d["stereo"].update(T_m=[-120.0, 0, 0]))
    with pytest.raises(CalibrationError, match=r"baseline of 120 m.*millimetres"):
        load(saved)


def test_not_json_and_not_a_calibration(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CalibrationError, match=r"not valid JSON \(line 1"):
        load(bad)
    with pytest.raises(CalibrationError, match=r"'format' is None"):
        from_json_dict({"version": 1})
    with pytest.raises(CalibrationError, match=r"cannot read calibration file"):
        load(tmp_path / "absent.json")


def test_errors_are_user_errors():
    assert issubclass(CalibrationError, ColdpickError)
