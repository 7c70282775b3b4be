"""Cold-store conditions, each on its own, on a synthetic frame with a known depth map."""

import numpy as np
import pytest

from sim.effects import Conditions, develop
from sim.errors import SimError

H, W = 180, 320
OFF = Conditions.preset("ideal")


@pytest.fixture(scope="module")
def frame():
    """A textured grey frame (uint8), depth rising left to right from 1 to 5 m, sky (inf) in the top rows."""
    rng = np.random.default_rng(0)
    image = np.clip(100 + 40 * rng.standard_normal((H, W, 3)), 0, 255).astype(np.uint8)
    depth = np.tile(np.linspace(1.0, 5.0, W, dtype=np.float32), (H, 1))
    depth[:10] = np.inf
    return image, depth


def _mean(image, depth, cond, **kw):
    return develop(image, depth, cond, **kw).mean


def test_ideal_changes_nothing(frame):
    image, depth = frame
    dev = develop(image, depth, OFF)
    assert dev.sigma is None
    assert np.array_equal(dev.sample(np.random.default_rng(1)), image)


def test_haze_pulls_far_things_toward_the_fog_colour(frame):
    image, depth = frame
    cond = OFF.replace(haze_per_m=0.3)
    out = _mean(image, depth, cond)
    fog = np.float32(cond.haze_bgr)
    # what is left of each column's difference from the fog colour (below the sky rows)
    left = np.abs(out[10:] - fog).mean(axis=(0, 2)) / np.abs(image[10:].astype(np.float32) - fog).mean(axis=(0, 2))
    np.testing.assert_allclose(left, np.exp(-0.3 * depth[20]), rtol=0.02)  # Beer-Lambert: exp(-k z)
    np.testing.assert_allclose(out[:10], np.broadcast_to(fog, out[:10].shape), atol=1e-3)  # nothing there: fog


def test_low_light_scales_the_signal(frame):
    image, depth = frame
    out = _mean(image, depth, OFF.replace(exposure=0.3))
    assert out.mean() == pytest.approx(0.3 * image.mean(), rel=0.01)


def test_glare_brightens_around_the_lamp_only(frame):
    image, depth = frame
    base = _mean(image, depth, OFF)
    out = _mean(image, depth, OFF.replace(glare=0.8), glare_px=np.array([[40.0, 30.0]]))
    lift = (out - base).mean(axis=2)
    assert lift[30, 40] > 60
    assert lift[30, 40] > 4 * lift[150, 300]
    assert np.all(lift >= -1e-3)


def test_condensation_softens_and_is_fixed_by_the_lens(frame):
    image, depth = frame
    cond = OFF.replace(condensation=0.6)
    a = _mean(image, depth, cond, lens_seed=3)
    b = _mean(image, depth, cond, lens_seed=3)
    c = _mean(image, depth, cond, lens_seed=4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    detail = np.abs(np.diff(image.astype(np.float32), axis=1)).mean()
    assert np.abs(np.diff(a, axis=1)).mean() < 0.8 * detail  # droplets and mist blur what is behind them


def test_motion_blur_smears_along_its_direction(frame):
    image, depth = frame
    out = _mean(image, depth, OFF.replace(motion_blur_px=9.0, motion_angle_deg=0.0))
    src = image.astype(np.float32)
    along = np.abs(np.diff(out, axis=1)).mean() / np.abs(np.diff(src, axis=1)).mean()
    across = np.abs(np.diff(out, axis=0)).mean() / np.abs(np.diff(src, axis=0)).mean()
    assert along < 0.5 * across


def test_sensor_noise_has_the_stated_strength_and_changes_every_frame(frame):
    image, depth = frame
    flat = np.full_like(image, 100)
    cond = OFF.replace(noise_sigma=3.0, shot_noise=0.5)
    dev = develop(flat, depth, cond)
    a = dev.sample(np.random.default_rng(1)).astype(np.float32)
    b = dev.sample(np.random.default_rng(2)).astype(np.float32)
    expected = np.sqrt(3.0**2 + 0.5**2 * 100)
    assert a.std() == pytest.approx(expected, rel=0.1)
    assert a.mean() == pytest.approx(100, abs=0.5)
    assert not np.array_equal(a, b)
    assert np.array_equal(a, dev.sample(np.random.default_rng(1)))


def test_vignetting_darkens_the_corners(frame):
    image, depth = frame
    flat = np.full_like(image, 200)
    out = _mean(flat, depth, OFF.replace(vignetting=0.4))
    assert out[H // 2, W // 2].mean() > 195 and out[0, 0].mean() < 0.75 * 200


def test_presets_and_sampling():
    assert Conditions.preset("harsh").haze_per_m > Conditions.preset("cold").haze_per_m > 0
    rng = np.random.default_rng(5)
    sampled = [Conditions.sample(rng) for _ in range(200)]
    for name in ("haze_per_m", "glare", "condensation", "motion_blur_px"):
        on = np.mean([getattr(c, name) > 0 for c in sampled])
        assert 0.1 < on < 0.8, name  # each effect is sometimes on, sometimes off
    assert min(c.exposure for c in sampled) < 0.4  # low light happens


def test_bad_conditions_are_refused():
    with pytest.raises(SimError, match="conditions.haze_per_m"):
        Conditions(haze_per_m=-1.0)
    with pytest.raises(SimError, match="unknown conditions preset 'foggy'"):
        Conditions.preset("foggy")
