"""Cold-store conditions and the camera: frost haze, low light, glare, condensation, motion blur, noise.

Each effect has its own knob in `Conditions` (0 turns it off). Applying them is split in two so that a
static scene need not be re-processed every frame:
  develop(...)  the deterministic part (haze from the depth map, glare, condensation on the lens window,
                motion blur, lens softness, exposure, vignetting) -> Developed, cache it;
  Developed.sample(rng)  per-frame sensor noise (read noise + photon noise) -> uint8 BGR.

    cond = Conditions.preset("cold")
    dev = develop(render.image, render.depth_m, cond, lens_seed=3)
    frame = dev.sample(np.random.default_rng(0))
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import cv2
import numpy as np

from sim.errors import SimError


@dataclass(frozen=True)
class Conditions:
    """What the air, the light and the lens are doing. Defaults are a clean, well-lit room."""

    haze_per_m: float = 0.0  # frost haze / fog extinction, 1/m (0.05 light haze .. 0.4 thick fog)
    haze_bgr: tuple[float, float, float] = (222.0, 218.0, 210.0)  # the colour of lit fog
    exposure: float = 1.0  # scene brightness gain; 0.3 is a dim cold store (noise then dominates)
    glare: float = 0.0  # 0..1, bloom and streaks around lamps in or near the view
    condensation: float = 0.0  # 0..1, droplets and mist on the camera window (cold air meets a warm housing)
    motion_blur_px: float = 0.0  # length of linear motion blur (the gantry moving during the exposure)
    motion_angle_deg: float = 0.0  # direction of that motion in the image, 0 = horizontal
    optics_sigma_px: float = 0.5  # lens softness, always present in a real camera
    vignetting: float = 0.25  # 0..1 light fall-off toward the corners
    noise_sigma: float = 1.5  # read noise, grey levels
    shot_noise: float = 0.35  # photon noise: sigma = shot_noise * sqrt(level), grey levels

    def __post_init__(self):
        checks = {
            "haze_per_m": (0.0, 5.0), "exposure": (0.02, 4.0), "glare": (0.0, 1.0), "condensation": (0.0, 1.0),
            "motion_blur_px": (0.0, 80.0), "optics_sigma_px": (0.0, 10.0), "vignetting": (0.0, 1.0),
            "noise_sigma": (0.0, 60.0), "shot_noise": (0.0, 10.0),
        }
        for name, (lo, hi) in checks.items():
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise SimError(f"conditions.{name} must be in [{lo}, {hi}], got {value}")

    @classmethod
    def preset(cls, name: str) -> "Conditions":
        """Named conditions: 'ideal' (no effects at all), 'clear', 'cold', 'harsh'."""
        presets = {
            "ideal": cls(optics_sigma_px=0.0, vignetting=0.0, noise_sigma=0.0, shot_noise=0.0),
            "clear": cls(),
            "cold": cls(haze_per_m=0.08, exposure=0.75, glare=0.25, condensation=0.15, noise_sigma=2.5),
            "harsh": cls(haze_per_m=0.25, exposure=0.4, glare=0.6, condensation=0.45, motion_blur_px=6.0,
                         motion_angle_deg=5.0, noise_sigma=4.0, shot_noise=0.6),
        }
        if name not in presets:
            raise SimError(f"unknown conditions preset {name!r}; expected one of {', '.join(presets)}")
        return presets[name]

    @classmethod
    def sample(cls, rng) -> "Conditions":
        """Random conditions for training data: mostly a working cold store, sometimes a bad day."""
        def often(p, lo, hi):
            return float(rng.uniform(lo, hi)) if rng.random() < p else 0.0

        return cls(
            haze_per_m=often(0.6, 0.02, 0.35),
            exposure=float(np.exp(rng.uniform(np.log(0.3), np.log(1.3)))),
            glare=often(0.35, 0.1, 0.8),
            condensation=often(0.3, 0.05, 0.6),
            motion_blur_px=often(0.2, 1.0, 9.0),
            motion_angle_deg=float(rng.normal(0.0, 15.0)),
            optics_sigma_px=float(rng.uniform(0.3, 1.0)),
            vignetting=float(rng.uniform(0.1, 0.45)),
            noise_sigma=float(rng.uniform(0.5, 5.0)),
            shot_noise=float(rng.uniform(0.1, 0.8)),
        )

    def replace(self, **changes) -> "Conditions":
        return dataclasses.replace(self, **changes)


NOISE_MARGIN_PX = 64


@functools.lru_cache(maxsize=4)
def _noise_field(shape: tuple[int, int, int]) -> np.ndarray:
    """A fixed unit-Gaussian field a little larger than a frame (H + 64, W + 64, C) float32."""
    h, w, c = shape
    rng = np.random.default_rng(0x5E75)
    return rng.standard_normal((h + NOISE_MARGIN_PX, w + NOISE_MARGIN_PX, c), dtype=np.float32)


@dataclass(eq=False)
class Developed:
    """An eye's image after every deterministic effect, ready for per-frame sensor noise."""

    mean: np.ndarray  # (H, W, 3) float32 expected grey levels
    sigma: np.ndarray | None  # (H, W, 3) float32 noise std per pixel, None = noiseless

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """One exposure: mean + Gaussian(sigma), quantized to uint8 BGR (H, W, 3).

        The unit noise is a window of a fixed Gaussian field at a random offset, sign and channel order
        (about 50 000 distinct patterns): per-pixel Gaussian and new every frame, at a tenth of the cost
        of drawing 2.8 million fresh normals.
        """
        if self.sigma is None:
            return cv2.convertScaleAbs(self.mean)
        h, w, c = self.mean.shape
        dy, dx = (int(v) for v in rng.integers(0, NOISE_MARGIN_PX, 2))
        unit = _noise_field((h, w, c))[dy : dy + h, dx : dx + w]
        order = rng.permutation(c)
        if not np.array_equal(order, np.arange(c)):
            unit = unit[..., order]
        noisy = cv2.multiply(unit, self.sigma, scale=1.0 if rng.random() < 0.5 else -1.0)
        cv2.add(noisy, self.mean, dst=noisy)
        return cv2.convertScaleAbs(cv2.max(noisy, 0.0))


def develop(
    image: np.ndarray,
    depth_m: np.ndarray,
    conditions: Conditions,
    glare_px: np.ndarray | None = None,
    lens_seed: int = 0,
) -> Developed:
    """Apply the deterministic effects to a clean render (H, W, 3) uint8 with its depth (H, W) metres.

    glare_px (N, 2) are the image positions of light sources (may lie outside the image); lens_seed fixes
    the droplet pattern on this eye's window.
    """
    c = conditions
    img = image.astype(np.float32)
    h, w = depth_m.shape
    if c.haze_per_m > 0:
        # depth is inf where nothing was drawn: exp(-inf) = 0, pure fog
        transmission = cv2.exp(np.float32(-c.haze_per_m) * depth_m)[..., None]
        img -= np.float32(c.haze_bgr)
        img *= transmission
        img += np.float32(c.haze_bgr)
    if c.glare > 0 and glare_px is not None and len(glare_px):
        img += _glare(np.asarray(glare_px, np.float64), (w, h), c.glare)
    if c.condensation > 0:
        img = _condensation(img, c.condensation, lens_seed)
    if c.motion_blur_px >= 1.0:
        img = cv2.filter2D(img, -1, _line_kernel(c.motion_blur_px, c.motion_angle_deg), borderType=cv2.BORDER_REFLECT)
    if c.optics_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), c.optics_sigma_px)
    gain = np.float32(c.exposure)
    if c.vignetting > 0:
        img *= _vignette((w, h), round(c.vignetting, 3))[..., None] * gain
    elif gain != 1.0:
        img *= gain
    np.clip(img, 0, 255, out=img)
    if c.noise_sigma == 0 and c.shot_noise == 0:
        return Developed(img, None)
    sigma = cv2.sqrt(np.float32(c.noise_sigma) ** 2 + np.float32(c.shot_noise) ** 2 * img)
    return Developed(img, sigma)


def _glare(centres_px: np.ndarray, size, strength: float) -> np.ndarray:
    """Bloom and a horizontal streak around each light (H, W, 3) float32 to add."""
    w, h = size
    scale = 4  # light fall-off is smooth: compute it at quarter resolution
    gw, gh = -(-w // scale), -(-h // scale)
    xs = (np.arange(gw, dtype=np.float32) + 0.5) * scale - 0.5
    ys = (np.arange(gh, dtype=np.float32) + 0.5) * scale - 0.5
    out = np.zeros((gh, gw), np.float32)
    for cx, cy in centres_px:
        dx2 = (xs - np.float32(cx))[None, :] ** 2
        dy2 = (ys - np.float32(cy))[:, None] ** 2
        r = 0.12 * w
        out += 160.0 * strength * np.exp(-(dx2 + dy2) / (2 * r * r))
        out += 60.0 * strength * np.exp(-dy2 / (2 * (0.01 * h) ** 2) - dx2 / (2 * (0.35 * w) ** 2))
    big = cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)
    return (big[..., None] * np.float32([0.95, 1.0, 1.0])).astype(np.float32)


def _condensation(img: np.ndarray, amount: float, lens_seed: int) -> np.ndarray:
    """Droplets (locally blurred and brightened) and a mist creeping in from the window's edges."""
    h, w = img.shape[:2]
    mask = _droplet_mask((w, h), round(amount, 3), lens_seed)
    soft = cv2.GaussianBlur(img, (0, 0), 6.0) * 1.05 + 12.0
    out = img * (1.0 - mask[..., None]) + soft * mask[..., None]
    return out


@functools.lru_cache(maxsize=8)
def _droplet_mask(size, amount: float, lens_seed: int) -> np.ndarray:
    """(H, W) float32 in 0..1: how much of each pixel is seen through water, fixed by the lens seed."""
    w, h = size
    rng = np.random.default_rng([lens_seed, 0xD209])
    mask = np.zeros((h, w), np.float32)
    n = int(amount * 220)
    for _ in range(n):
        centre = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
        radius = int(rng.uniform(0.004, 0.02) * w)
        cv2.circle(mask, centre, radius, float(rng.uniform(0.5, 1.0)), -1, cv2.LINE_AA)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    edge = np.minimum.reduce([xx, yy, w - 1 - xx, h - 1 - yy]) / (0.5 * min(w, h))
    mist = np.clip(1.0 - edge / max(0.05, amount * 0.6), 0.0, 1.0) * amount
    return np.clip(cv2.GaussianBlur(mask, (0, 0), 1.5) + mist, 0.0, 1.0)


def _line_kernel(length_px: float, angle_deg: float) -> np.ndarray:
    """A normalized linear motion-blur kernel."""
    size = int(np.ceil(length_px)) | 1
    kernel = np.zeros((size, size), np.float32)
    c = size // 2
    dx, dy = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    half = (length_px - 1) / 2
    p0 = (int(round(c - dx * half)), int(round(c - dy * half)))
    p1 = (int(round(c + dx * half)), int(round(c + dy * half)))
    cv2.line(kernel, p0, p1, 1.0, 1, cv2.LINE_AA)
    return kernel / kernel.sum()


@functools.lru_cache(maxsize=8)
def _vignette(size, strength: float) -> np.ndarray:
    w, h = size
    xs = (np.arange(w, dtype=np.float32) - (w - 1) / 2) / (w / 2)
    ys = (np.arange(h, dtype=np.float32) - (h - 1) / 2) / (w / 2)
    r2 = xs[None, :] ** 2 + ys[:, None] ** 2
    return (1.0 - strength * np.clip(r2 / 1.3, 0, 1) ** 1.5).astype(np.float32)
