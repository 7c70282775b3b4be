"""Procedural cardboard: varied board, corrugation, print, tape and barcode labels, sized in metres."""

import cv2
import numpy as np

from sim import textures

TEXEL_M = 0.002  # 2 mm texels: a 0.4 x 0.3 m face is 200 x 150


def _styles(n=60, **override):
    rng = np.random.default_rng(7)
    out = []
    for _ in range(n):
        style = textures.carton_style(rng)
        style.update(override)
        out.append(style)
    return out


def test_board_colour_varies_in_hue_and_brightness():
    faces = [textures.cardboard(s, "front", 200, 150, TEXEL_M) for s in _styles(print=False, label=False, tape="none",
                                                                             frost=0.0, scuffs=0)]
    hsv = np.array([cv2.cvtColor(f, cv2.COLOR_BGR2HSV).reshape(-1, 3).mean(0) for f in faces])
    assert np.ptp(hsv[:, 0]) > 5 and np.ptp(hsv[:, 2]) > 50  # hue and value differ carton to carton
    kinds = {s["kind"] for s in _styles()}
    assert kinds == {"kraft", "white", "printed"}


def test_corrugation_ripples_at_5_to_8_mm():
    style = _styles(1, print=False, label=False, tape="none", frost=0.0, scuffs=0)[0]
    face = textures.cardboard(style, "front", 400, 150, 0.001).astype(np.float32)[..., 1]
    profile = face[20:-20, 20:-20].mean(axis=0)
    profile -= profile.mean()
    spectrum = np.abs(np.fft.rfft(profile))
    freqs = np.fft.rfftfreq(len(profile), d=0.001)  # cycles per metre
    band = (freqs > 50) & (freqs < 500)  # finer than the mottle, coarser than the grain
    peak = freqs[band][np.argmax(spectrum[band])]
    assert 1 / 0.0085 < peak < 1 / 0.0045
    assert spectrum[band].max() > 3 * np.median(spectrum[band])
    top = textures.cardboard(style, "top", 400, 150, 0.001).astype(np.float32)[..., 1]
    top_profile = top[20:-20, 20:-20].mean(axis=0)
    top_spectrum = np.abs(np.fft.rfft(top_profile - top_profile.mean()))
    assert top_spectrum[band].max() < 0.5 * spectrum[band].max()  # flutes show on the sides, not the flaps


def test_print_tape_and_label_are_where_a_carton_has_them():
    plain = _styles(1, print=False, label=False, tape="none", frost=0.0, scuffs=0, base_bgr=np.float32([60, 110, 160]))[0]
    base = textures.cardboard(plain, "front", 200, 150, TEXEL_M).astype(np.float32)
    printed = textures.cardboard(dict(plain, print=True, ink_bgr=np.float32([30, 30, 30])), "front", 200, 150, TEXEL_M)
    assert (printed.mean(2) < base.mean(2) - 40).mean() > 0.01  # dark ink strokes
    taped = textures.cardboard(dict(plain, tape="tan", tape_w_m=0.05), "front", 200, 150, TEXEL_M).astype(np.float32)
    changed = np.abs(taped - base).mean(2) > 10
    cols = np.flatnonzero(changed[:5].any(0))
    assert abs(len(cols) - 0.05 / TEXEL_M) <= 2 and abs(cols.mean() - 100) < 2  # 5 cm tape down the middle
    assert not changed[-20:].any()  # it runs down 5-8 cm, not the whole face
    labelled = textures.cardboard(dict(plain, label=True), "front", 200, 150, TEXEL_M).astype(np.float32)
    white = labelled.mean(2) > 200
    ys, xs = np.nonzero(white)
    label_m = ((xs.max() - xs.min() + 1) * TEXEL_M, (ys.max() - ys.min() + 1) * TEXEL_M)
    assert 0.078 <= label_m[0] <= 0.122 and 0.048 <= label_m[1] <= 0.082  # an 8-12 x 5-8 cm paper label
    bars = labelled[ys.min() : ys.max(), xs.min() : xs.max()].mean(2) < 60
    assert bars.mean() > 0.1  # with barcode bars on it


def test_features_are_sized_in_metres_not_texels():
    style = _styles(1, print=False, label=False, frost=0.0, scuffs=0, tape="tan", tape_w_m=0.048)[0]
    widths_m = []
    for texel_m in (0.001, 0.004):
        w, h = int(0.4 / texel_m), int(0.3 / texel_m)
        top = textures.cardboard(style, "top", w, h, texel_m).astype(np.float32)
        bare = textures.cardboard(dict(style, tape="none"), "top", w, h, texel_m).astype(np.float32)
        cols = np.flatnonzero((np.abs(top - bare).mean(2) > 10).mean(0) > 0.5)
        widths_m.append(len(cols) * texel_m)
    assert abs(widths_m[0] - 0.048) < 0.003 and abs(widths_m[1] - 0.048) < 0.005


def test_textures_are_deterministic():
    style = _styles(1)[0]
    a = textures.cardboard(style, "front", 120, 90, 0.003)
    b = textures.cardboard(style, "front", 120, 90, 0.003)
    c = textures.cardboard(style, "left", 120, 90, 0.003)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    rng = lambda: np.random.default_rng(3)  # noqa: E731
    for make in (lambda r: textures.crate_side(r, 120, 90, 0.003, (200, 100, 30)), lambda r: textures.sack(r, 120, 90, 0.003),
                 lambda r: textures.wrapped_goods(r, 120, 90, 0.003), lambda r: textures.film(r, 120, 90, 0.003)):
        assert np.array_equal(make(rng()), make(rng()))
    assert textures.film(rng(), 120, 90, 0.003).shape == (90, 120, 4)  # film carries its own alpha
