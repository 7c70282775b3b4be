"""letterbox: yolov5's geometry, and an exact inverse back to source pixels."""

import numpy as np
import pytest

from edge_runtime import fastpath
from edge_runtime.letterbox import BlobWriter, letterbox, to_blob


def _image(h, w, seed=0):
    return np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)


def test_720p_into_416_square_pads_top_and_bottom():
    padded, lb = letterbox(_image(720, 1280), (416, 416))
    assert padded.shape == (416, 416, 3)
    assert lb.shape_hw == (416, 416) and lb.src_shape_hw == (720, 1280)
    assert lb.pad_xy == (0, 91)  # 1280 -> 416 wide, 720 -> 234 high, (416 - 234) / 2 = 91
    assert lb.gain == pytest.approx(416 / 1280)
    assert (padded[:91] == 114).all() and (padded[91 + 234:] == 114).all()


def test_rectangular_input_and_custom_colour():
    padded, lb = letterbox(_image(720, 1280), (384, 640), color=(0, 10, 20))
    assert padded.shape == (384, 640, 3)
    assert lb.pad_xy == (0, 12) and tuple(padded[0, 0]) == (0, 10, 20)


def test_auto_pads_only_to_the_stride():
    padded, lb = letterbox(_image(720, 1280), (640, 640), auto=True, stride=32)
    assert padded.shape == (384, 640, 3)  # 360 rounded up to a multiple of 32
    assert lb.pad_xy == (0, 12)


def test_no_scaleup_keeps_small_images_small():
    padded, lb = letterbox(_image(100, 200), (416, 416), scaleup=False)
    assert lb.gain_xy == (1.0, 1.0) and padded.shape == (416, 416, 3)
    assert lb.pad_xy == (108, 158)


@pytest.mark.parametrize(("src_hw", "dst_hw"), [((720, 1280), (416, 416)), ((480, 640), (384, 640)),
                                                ((1000, 333), (416, 416)), ((416, 416), (416, 416))])
def test_boxes_round_trip_through_the_record(src_hw, dst_hw):
    _, lb = letterbox(_image(*src_hw), dst_hw)
    rng = np.random.default_rng(1)
    h, w = src_hw
    xy1 = rng.uniform(0, [w - 50, h - 50], (20, 2))
    src = np.concatenate((xy1, xy1 + rng.uniform(5, 50, (20, 2)), rng.random((20, 2))), 1).astype(np.float32)
    back = lb.boxes_to_source(lb.boxes_to_input(src))
    np.testing.assert_allclose(back, src, atol=1e-3)


def test_box_on_the_resized_content_maps_to_the_source_corners():
    _, lb = letterbox(_image(720, 1280), (416, 416))
    content = np.array([[0, 91, 416, 91 + 234, 0.9, 0]], np.float32)
    np.testing.assert_allclose(lb.boxes_to_source(content)[0, :4], [0, 0, 1280, 720], atol=1e-3)
    outside = np.array([[-10, 0, 500, 50]], np.float32)
    clipped = lb.boxes_to_source(outside)[0]
    assert clipped[0] == 0 and clipped[1] == 0 and clipped[2] == 1280


def test_empty_boxes():
    _, lb = letterbox(_image(720, 1280), (416, 416))
    assert lb.boxes_to_source(np.zeros((0, 6), np.float32)).shape == (0, 6)


def test_blob_is_rgb_nchw_zero_to_one_and_reuses_the_buffer():
    img = np.zeros((2, 3, 3), np.uint8)
    img[..., 0] = 255  # blue in BGR
    buf = np.full((1, 3, 2, 3), -1, np.float32)
    out = to_blob(img, out=buf)
    assert out is buf and out.dtype == np.float32
    assert (out[0, 2] == 1).all() and (out[0, :2] == 0).all()  # blue lands in the last (B of RGB) channel
    with pytest.raises(ValueError, match="blob buffer"):
        to_blob(img, out=np.zeros((1, 3, 4, 4), np.float32))


def test_rejects_non_colour_images():
    with pytest.raises(ValueError, match="HxWx3"):
        letterbox(np.zeros((10, 10), np.uint8), (32, 32))


FAST = pytest.mark.parametrize("fast", [False, pytest.param(True, marks=pytest.mark.skipif(
    fastpath.kernels is None, reason=fastpath.description))], ids=["reference", "compiled"])


@FAST
@pytest.mark.parametrize("src_hw, shape_hw", [((720, 1280), (384, 640)), ((720, 1280), (640, 640)),
                                              ((480, 640), (416, 416)), ((384, 640), (384, 640)),
                                              ((300, 200), (416, 416))])
def test_blob_writer_gives_the_same_blob_and_record_as_letterbox_then_to_blob(src_hw, shape_hw, fast):
    rng = np.random.default_rng(7)
    writer = BlobWriter(shape_hw, (114, 114, 114), fast=fast)
    for _ in range(2):  # the second frame reuses the layout (border written once)
        img = rng.integers(0, 256, (*src_hw, 3), dtype=np.uint8)
        padded, lb = letterbox(img, shape_hw, color=(114, 114, 114))
        assert writer(img) == lb
        np.testing.assert_array_equal(writer.blob, to_blob(padded))


@FAST
def test_blob_writer_follows_a_change_of_source_size_and_takes_strided_views(fast):
    rng = np.random.default_rng(8)
    writer = BlobWriter((384, 640), fast=fast)
    sbs = rng.integers(0, 256, (720, 2560, 3), dtype=np.uint8)
    for img in (sbs[:, :1280], rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), sbs[:, 1280:]):
        padded, lb = letterbox(img, (384, 640))
        assert writer(img) == lb
        np.testing.assert_array_equal(writer.blob, to_blob(padded))
    with pytest.raises(ValueError, match="HxWx3"):
        writer(np.zeros((10, 10), np.uint8))
