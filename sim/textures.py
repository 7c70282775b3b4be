"""Procedural surface textures: cardboard (corrugation, print, tape, barcode labels, frost) and the props.

Every function takes a numpy Generator, a size in texels and the texel size in metres, and returns a
BGR uint8 raster (h, w, 3) (BGRA for translucent film). Features are sized in metres, so a carton looks
the same whatever the texel density it is rendered at. Fine grain comes from a fixed noise bank (built
once per process from a constant seed) cropped at random offsets: cheap, and still deterministic.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

FONTS = (cv2.FONT_HERSHEY_SIMPLEX, cv2.FONT_HERSHEY_DUPLEX, cv2.FONT_HERSHEY_TRIPLEX, cv2.FONT_HERSHEY_COMPLEX)
PRINT_WORDS = (
    "KEEP FROZEN", "-18 C", "FRAGILE", "THIS SIDE UP", "FROZEN FOOD", "NET 12 KG", "POLAR", "NORDFROST",
    "ICEPAK", "FISH", "BERRIES", "MEAT", "PRODUCT OF", "LOT 2291", "STORE BELOW -18 C", "CHILLED", "24 x 500 g",
)
FACES = ("front", "back", "left", "right", "top", "bottom")
INKS_BGR = ((30, 30, 30), (120, 50, 20), (30, 30, 150), (40, 100, 30), (20, 60, 110))


@functools.lru_cache(maxsize=1)
def noise_bank() -> dict[str, np.ndarray]:
    """Fixed seamless noise tiles (512 x 512 float32, zero mean, unit std): fine grain, fibre and mottle."""
    rng = np.random.default_rng(20231334)
    tiles = {}
    for name, sigma_x, sigma_y in (("fine", 1.2, 1.2), ("fibre", 6.0, 1.0), ("mottle", 12.0, 12.0)):
        white = rng.normal(0, 1, (512, 512)).astype(np.float32)
        pad = 48  # blur a wrapped copy, so that the tile repeats without seams
        wrapped = np.pad(white, pad, mode="wrap")
        tile = cv2.GaussianBlur(wrapped, (0, 0), sigmaX=sigma_x, sigmaY=sigma_y)[pad:-pad, pad:-pad]
        tiles[name] = (tile - tile.mean()) / tile.std()
    return tiles


def noise(rng, name: str, w: int, h: int) -> np.ndarray:
    """A (h, w) float32 crop of a noise tile at a random offset, tiled when it does not fit."""
    tile = noise_bank()[name]
    y0, x0 = (int(v) for v in rng.integers(0, 512, 2))
    if y0 + h <= 512 and x0 + w <= 512:
        return tile[y0 : y0 + h, x0 : x0 + w]
    return np.tile(tile, (-(-(y0 + h) // 512), -(-(x0 + w) // 512)))[y0 : y0 + h, x0 : x0 + w]


def _px(metres: float, texel_m: float) -> int:
    return max(1, int(round(metres / texel_m)))


def to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def hsv_bgr(h: float, s: float, v: float) -> np.ndarray:
    pixel = np.uint8([[[int(h) % 180, int(np.clip(s, 0, 255)), int(np.clip(v, 0, 255))]]])
    return cv2.cvtColor(pixel, cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32)


# --- cardboard --------------------------------------------------------------------------------------


def carton_style(rng) -> dict:
    """One carton's look, shared by its faces: board colour, print, tape, label and frost choices."""
    kind = rng.choice(["kraft", "kraft", "kraft", "white", "printed"])
    if kind == "kraft":
        base = hsv_bgr(rng.uniform(10, 17), rng.uniform(85, 150), rng.uniform(135, 200))
    elif kind == "white":
        base = hsv_bgr(rng.uniform(10, 25), rng.uniform(5, 30), rng.uniform(195, 235))
    else:
        base = hsv_bgr(rng.uniform(0, 180), rng.uniform(60, 160), rng.uniform(110, 200))
    return {
        "kind": str(kind),
        "base_bgr": base,
        "ink_bgr": np.float32(INKS_BGR[int(rng.integers(len(INKS_BGR)))]),
        "print": bool(rng.random() < 0.75),
        "words": [str(w) for w in rng.choice(PRINT_WORDS, size=3, replace=False)],
        "font": int(FONTS[int(rng.integers(len(FONTS)))]),
        "tape": str(rng.choice(["tan", "tan", "clear", "white", "none"])),
        "tape_w_m": float(rng.choice([0.048, 0.050, 0.075])),
        "label": bool(rng.random() < 0.6),
        "frost": float(rng.uniform(0.0, 1.0) ** 2),
        "scuffs": int(rng.integers(0, 4)),
        "seed": int(rng.integers(2**31)),
    }


def cardboard(style: dict, face: str, w: int, h: int, texel_m: float) -> np.ndarray:
    """One face of a carton (h, w, 3) uint8. face is 'front', 'back', 'left', 'right', 'top' or 'bottom'."""
    rng = np.random.default_rng([style["seed"], FACES.index(face)])
    base = style["base_bgr"]
    img = np.empty((h, w, 3), np.float32)
    img[:] = base * rng.uniform(0.93, 1.05)
    grain = 7.0 * noise(rng, "mottle", w, h) + 4.0 * noise(rng, "fibre", w, h) + 5.0 * noise(rng, "fine", w, h)
    # Corrugation flutes run vertically on the front and sides: a faint ripple, 5-8 mm pitch.
    if face != "top" and face != "bottom":
        pitch_px = max(2.0, rng.uniform(0.005, 0.008) / texel_m)
        grain += 1.8 * np.sin(2 * np.pi * np.arange(w, dtype=np.float32) / pitch_px)[None, :]
    img += grain[..., None]
    # Folded edges take the light differently: a darker rim about 8 mm wide.
    rim = _px(0.008, texel_m)
    img[:rim] *= 0.88
    img[-rim:] *= 0.9
    img[:, :rim] *= 0.9
    img[:, -rim:] *= 0.9
    if face in ("top", "bottom"):
        seam_y = h // 2
        cv2.line(img, (0, seam_y), (w - 1, seam_y), (base * 0.55).tolist(), max(1, _px(0.003, texel_m)))
    if style["print"] and face in ("front", "back", "left", "right"):
        _print_face(img, rng, style, w, h, texel_m, big=face in ("front", "back"))
    if style["tape"] != "none":
        _tape(img, rng, style, face, w, h, texel_m)
    if style["label"] and face == "front":
        _barcode_label(img, rng, w, h, texel_m)
    for _ in range(style["scuffs"]):
        centre = (int(rng.integers(w)), int(rng.integers(h)))
        axes = (_px(rng.uniform(0.01, 0.05), texel_m), _px(rng.uniform(0.005, 0.02), texel_m))
        overlay = img.copy()
        cv2.ellipse(overlay, centre, axes, float(rng.uniform(0, 180)), 0, 360, (base * 0.7).tolist(), -1)
        cv2.addWeighted(overlay, 0.35, img, 0.65, 0, dst=img)
    if style["frost"] > 0.15:
        _frost(img, rng, style["frost"], face, w, h, texel_m)
    return to_u8(img)


def _print_face(img, rng, style, w, h, texel_m, big: bool) -> None:
    ink = style["ink_bgr"].tolist()
    ink_mask = np.zeros((h, w), np.uint8)  # cv2.putText draws on 8-bit images only
    font = style["font"]
    words = style["words"] if big else style["words"][1:2]
    width_m, height_m = w * texel_m, h * texel_m
    y = rng.uniform(0.15, 0.3) * h
    for i, word in enumerate(words):
        target_w = (0.75 if i == 0 else 0.45) * width_m / texel_m
        (tw, th), _ = cv2.getTextSize(word, font, 1.0, 2)
        scale = min(target_w / max(tw, 1), 0.18 * height_m / texel_m / max(th, 1))
        thickness = max(1, int(round(scale * (3 if i == 0 else 2))))
        x = rng.uniform(0.05, 0.95) * w - 0.5 * tw * scale
        x = float(np.clip(x, 0.04 * w, max(0.04 * w, w - tw * scale - 0.04 * w)))
        y += th * scale * 1.6
        if y > 0.92 * h:
            break
        cv2.putText(ink_mask, word, (int(x), int(y)), font, scale, 255, thickness, cv2.LINE_AA)
    coverage = ink_mask.astype(np.float32)[..., None] * (rng.uniform(0.75, 0.95) / 255.0)  # worn print
    img *= 1.0 - coverage
    img += coverage * style["ink_bgr"]
    if big and rng.random() < 0.6:
        # "This side up" arrows or a logo disc.
        size = _px(rng.uniform(0.03, 0.06), texel_m)
        cx, cy = int(rng.uniform(0.1, 0.3) * w), int(rng.uniform(0.7, 0.9) * h)
        if rng.random() < 0.5:
            for dx in (0, int(size * 0.9)):
                pts = np.array([[cx + dx, cy - size], [cx + dx - size // 2, cy], [cx + dx + size // 2, cy]], np.int32)
                cv2.fillConvexPoly(img, pts, ink, cv2.LINE_AA)
                cv2.rectangle(img, (cx + dx - size // 6, cy), (cx + dx + size // 6, cy + size), ink, -1)
        else:
            cv2.circle(img, (cx, cy), size, ink, max(1, size // 5), cv2.LINE_AA)


def _tape(img, rng, style, face, w, h, texel_m) -> None:
    """Sealing tape along the top seam, running down the front and back faces by 5-8 cm."""
    colour = {"tan": (95, 150, 190), "clear": None, "white": (225, 228, 230)}[style["tape"]]
    half = _px(style["tape_w_m"] / 2, texel_m)
    if face in ("top", "bottom"):
        x0, x1, y0, y1 = w // 2 - half, w // 2 + half, 0, h
    elif face in ("front", "back"):
        x0, x1, y0, y1 = w // 2 - half, w // 2 + half, 0, _px(rng.uniform(0.05, 0.08), texel_m)
    else:
        return
    region = img[max(0, y0) : min(h, y1), max(0, x0) : min(w, x1)]
    if colour is None:
        region *= 1.08  # clear tape: a faint sheen over the board
        region += 6.0
    else:
        region[:] = region * 0.25 + np.float32(colour) * 0.75
    np.clip(region, 0, 255, out=region)


def _barcode_label(img, rng, w, h, texel_m) -> None:
    """A white shipping label: barcode bars and a few text lines, 8-12 cm wide."""
    lw, lh = _px(rng.uniform(0.08, 0.12), texel_m), _px(rng.uniform(0.05, 0.08), texel_m)
    if lw >= w - 4 or lh >= h - 4:
        return
    x0 = int(rng.integers(2, w - lw - 1))
    y0 = int(rng.integers(max(2, h // 3), max(h // 3 + 1, h - lh - 1)))
    label = barcode_label(rng, lw, lh)
    img[y0 : y0 + lh, x0 : x0 + lw] = label


def barcode_label(rng, w: int, h: int) -> np.ndarray:
    """A paper label with a barcode (h, w, 3) float32: reused as a loose-label hard negative."""
    label = np.full((h, w, 3), rng.uniform(215, 240), np.float32)
    label += 2.0 * noise(rng, "fine", w, h)[..., None]
    bar_top, bar_bottom = int(0.12 * h), int(0.62 * h)
    x = int(0.08 * w)
    while x < 0.92 * w:
        bar = max(1, int(rng.integers(1, 4) * max(1, w // 90)))
        if rng.random() < 0.55:
            label[bar_top:bar_bottom, x : x + bar] = 25
        x += bar + max(1, int(rng.integers(1, 3) * max(1, w // 110)))
    for row in range(2):
        y = int((0.72 + 0.13 * row) * h)
        cv2.line(label, (int(0.08 * w), y), (int(rng.uniform(0.4, 0.9) * w), y), (60, 60, 60), max(1, h // 30))
    return label


def _frost(img, rng, amount: float, face: str, w: int, h: int, texel_m: float) -> None:
    """Hoar frost: a whitish bloom, strongest along the top edge and on top faces."""
    if face == "top":
        weight = np.full((h, 1), 0.6, np.float32)
    else:
        weight = np.exp(-np.arange(h, dtype=np.float32) / max(1.0, 0.2 * h))[:, None]
    speckle = np.clip(noise(rng, "fine", w, h) * 0.6 + noise(rng, "mottle", w, h) * 0.8, 0, None)
    frost = amount * weight * (0.35 + 0.4 * speckle)
    img += (np.float32([238, 236, 230]) - img) * np.clip(frost, 0, 0.85)[..., None]


# --- props -------------------------------------------------------------------------------------------


def concrete_floor(rng, w: int, h: int, texel_m: float) -> np.ndarray:
    """Sealed concrete: grey, stained, with a yellow painted aisle line."""
    img = np.empty((h, w, 3), np.float32)
    img[:] = hsv_bgr(rng.uniform(10, 30), rng.uniform(5, 25), rng.uniform(95, 140))
    img += (10.0 * noise(rng, "mottle", w, h) + 4.0 * noise(rng, "fine", w, h))[..., None]
    stains = cv2.resize(rng.normal(0, 1, (max(2, h // 64), max(2, w // 64))).astype(np.float32), (w, h))
    img *= (1.0 + 0.06 * stains)[..., None]
    if rng.random() < 0.7:
        x = int(rng.uniform(0.1, 0.9) * w)
        cv2.rectangle(img, (x, 0), (x + _px(0.1, texel_m), h), (40, 170, 205), -1)
    return to_u8(img)


def wall_panels(rng, w: int, h: int, texel_m: float) -> np.ndarray:
    """Insulated sandwich panels of a cold room: off-white, ribbed, with vertical seams every ~1.1 m."""
    img = np.empty((h, w, 3), np.float32)
    img[:] = hsv_bgr(rng.uniform(90, 110), rng.uniform(0, 20), rng.uniform(170, 215))
    img += (5.0 * noise(rng, "mottle", w, h))[..., None]
    rib = _px(rng.uniform(0.08, 0.15), texel_m)
    img[:, :] *= (1.0 - 0.04 * (np.arange(w) % rib < max(1, rib // 6)))[None, :, None].astype(np.float32)
    seam = _px(rng.uniform(1.0, 1.2), texel_m)
    for x in range(int(rng.integers(0, seam)), w, seam):
        cv2.line(img, (x, 0), (x, h), (90, 90, 90), max(1, _px(0.006, texel_m)))
    return to_u8(img)


def pallet_front(rng, w: int, h: int, texel_m: float, plastic: bool) -> np.ndarray:
    """The visible side of a pallet: three blocks (or feet) with two dark fork openings."""
    if plastic:
        colour = hsv_bgr(rng.choice([105, 110, 0, 60]), rng.uniform(120, 200), rng.uniform(70, 140))
    else:
        colour = hsv_bgr(rng.uniform(12, 20), rng.uniform(70, 120), rng.uniform(120, 175))
    img = np.empty((h, w, 3), np.float32)
    img[:] = colour
    grain = noise(rng, "fibre", w, h) * (7.0 if not plastic else 2.0)
    img += grain[..., None]
    deck = max(1, int(0.22 * h))
    block = int(0.12 * w)
    for x0 in (block, w // 2 + block // 2):
        opening = img[deck : h - max(1, int(0.12 * h)), x0 : x0 + int(0.38 * w) - block]
        opening *= 0.15
    return to_u8(img)


def wood_or_plastic(rng, w: int, h: int, texel_m: float, plastic: bool) -> np.ndarray:
    """Top and side boards of a pallet, or any plain wooden / plastic surface."""
    colour = (hsv_bgr(rng.choice([105, 110, 0]), rng.uniform(120, 200), rng.uniform(70, 140)) if plastic
              else hsv_bgr(rng.uniform(12, 20), rng.uniform(70, 120), rng.uniform(120, 175)))
    img = np.empty((h, w, 3), np.float32)
    img[:] = colour
    img += (noise(rng, "fibre", w, h) * (6.0 if not plastic else 2.0))[..., None]
    return to_u8(img)


def rack_steel(rng, w: int, h: int, texel_m: float, colour: str, holes: bool) -> np.ndarray:
    """Painted rack steel (orange beams, blue or orange uprights), uprights with a punched hole column."""
    hue = {"orange": 12, "blue": 108, "grey": 100}[colour]
    sat = 20 if colour == "grey" else 200
    img = np.empty((h, w, 3), np.float32)
    img[:] = hsv_bgr(hue, sat * rng.uniform(0.8, 1.0), rng.uniform(120, 190))
    img += (3.0 * noise(rng, "mottle", w, h))[..., None]
    if holes:
        pitch = _px(0.05, texel_m)
        hw, hh = max(1, _px(0.008, texel_m)), max(1, _px(0.016, texel_m))
        for y in range(pitch // 2, h, pitch):
            for x in (w // 3, 2 * w // 3):
                cv2.rectangle(img, (x - hw, y - hh), (x + hw, y + hh), (25, 25, 25), -1)
    return to_u8(img)


def crate_side(rng, w: int, h: int, texel_m: float, colour_bgr) -> np.ndarray:
    """A plastic crate wall: bright moulded colour with rows of dark ventilation slots."""
    img = np.empty((h, w, 3), np.float32)
    img[:] = colour_bgr
    img += (2.0 * noise(rng, "fine", w, h))[..., None]
    slot_w, slot_h = _px(0.05, texel_m), _px(0.012, texel_m)
    for y in range(_px(0.04, texel_m), h - _px(0.03, texel_m), _px(0.035, texel_m)):
        for x in range(_px(0.03, texel_m), w - slot_w - _px(0.02, texel_m), slot_w + _px(0.02, texel_m)):
            cv2.rectangle(img, (x, y), (x + slot_w, y + slot_h), (20, 20, 20), -1)
    cv2.rectangle(img, (0, 0), (w - 1, _px(0.025, texel_m)), (np.float32(colour_bgr) * 1.15).tolist(), -1)
    return to_u8(img)


def sack(rng, w: int, h: int, texel_m: float) -> np.ndarray:
    """A woven polypropylene sack: pale, cross-hatched weave, a printed stripe and shading folds."""
    img = np.empty((h, w, 3), np.float32)
    img[:] = hsv_bgr(rng.uniform(15, 25), rng.uniform(10, 50), rng.uniform(175, 225))
    weave_px = max(2.0, 0.003 / texel_m)
    xs, ys = np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32)
    weave = np.sin(2 * np.pi * xs / weave_px)[None, :] * np.sin(2 * np.pi * ys / weave_px)[:, None]
    img += (5.0 * weave + 4.0 * noise(rng, "mottle", w, h))[..., None]
    folds = np.cos(np.pi * (ys / max(1, h - 1) - 0.5))[:, None] * np.cos(np.pi * (xs / max(1, w - 1) - 0.5))[None, :]
    img *= (0.75 + 0.25 * folds)[..., None]
    if rng.random() < 0.7:
        y = int(rng.uniform(0.3, 0.6) * h)
        cv2.rectangle(img, (0, y), (w, y + _px(0.05, texel_m)), tuple(float(c) for c in INKS_BGR[int(rng.integers(5))]), -1)
    return to_u8(img)


def wrapped_goods(rng, w: int, h: int, texel_m: float) -> np.ndarray:
    """Goods under opaque stretch wrap: blurred blocks behind a milky film with glossy streaks."""
    img = np.empty((h, w, 3), np.float32)
    img[:] = hsv_bgr(rng.uniform(0, 180), rng.uniform(0, 60), rng.uniform(120, 180))
    for _ in range(int(rng.integers(3, 9))):
        x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
        x1, y1 = x0 + _px(rng.uniform(0.2, 0.5), texel_m), y0 + _px(rng.uniform(0.2, 0.4), texel_m)
        cv2.rectangle(img, (x0, y0), (x1, y1), hsv_bgr(rng.uniform(8, 20), 110, rng.uniform(110, 170)).tolist(), -1)
    img = cv2.GaussianBlur(img, (0, 0), max(1.0, 0.02 / texel_m))
    img = img * 0.55 + 0.45 * 215.0
    _film_streaks(img, rng, w, h, texel_m)
    return to_u8(img)


def film(rng, w: int, h: int, texel_m: float) -> np.ndarray:
    """Loose stretch film (h, w, 4) BGRA: mostly transparent, milky where folded, with specular streaks."""
    rgb = np.full((h, w, 3), 225.0, np.float32)
    alpha = 0.18 + 0.12 * np.clip(noise(rng, "mottle", w, h), -1, 2)
    _film_streaks(rgb, rng, w, h, texel_m, alpha=alpha)
    rgba = np.dstack([rgb, np.clip(alpha, 0.05, 0.7) * 255.0])
    return to_u8(rgba)


def _film_streaks(img, rng, w, h, texel_m, alpha: np.ndarray | None = None) -> None:
    for _ in range(int(rng.integers(4, 12))):
        y = int(rng.integers(0, h))
        slope = rng.uniform(-0.15, 0.15)
        thickness = max(1, _px(rng.uniform(0.004, 0.02), texel_m))
        cv2.line(img, (0, y), (w, int(y + slope * w)), (250, 250, 250), thickness, cv2.LINE_AA)
        if alpha is not None:
            cv2.line(alpha, (0, y), (w, int(y + slope * w)), 0.6, thickness, cv2.LINE_AA)
