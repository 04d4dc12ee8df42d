"""Procedural textures for the synthetic lab: drapes, floor, ceiling, table, toys, the partner.

Sizes are in texels and features in metres (``texel_m`` metres per texel), so a scene looks
the same at every rendering resolution. All functions are deterministic given ``rng``.
Images are (h, w, 3) uint8 RGB; alpha masks (h, w) uint8.
"""

from __future__ import annotations

import cv2
import numpy as np

SKIN_TONES = np.array([
    [241, 194, 160], [224, 172, 138], [198, 140, 105], [165, 114, 80], [120, 80, 56], [92, 62, 45],
], dtype=np.float32)
TOY_COLOURS = np.array([
    [220, 30, 35], [245, 200, 20], [30, 90, 210], [40, 170, 60], [250, 120, 20], [150, 50, 170],
    [240, 90, 160], [20, 180, 190],
], dtype=np.float32)


def value_noise(rng: np.random.Generator, h: int, w: int, cell_px: float, channels: int = 1) -> np.ndarray:
    """(h, w, channels) float32 smooth noise in about [0, 1] with features ``cell_px`` texels wide."""
    gh, gw = int(np.ceil(h / max(cell_px, 1.0))) + 3, int(np.ceil(w / max(cell_px, 1.0))) + 3
    coarse = rng.random((gh, gw, channels), dtype=np.float32)
    full = cv2.resize(coarse, (int(round(gw * cell_px)), int(round(gh * cell_px))), interpolation=cv2.INTER_CUBIC)
    full = full.reshape(full.shape[0], full.shape[1], channels)
    oy, ox = int(cell_px), int(cell_px)
    out = full[oy:oy + h, ox:ox + w]
    if out.shape[:2] != (h, w):  # tiny textures: fall back to a plain resize
        out = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC).reshape(h, w, channels)
    return np.ascontiguousarray(out)


def fractal_noise(rng: np.random.Generator, h: int, w: int, cell_px: float, octaves: int = 3,
                  channels: int = 1) -> np.ndarray:
    """(h, w, channels) float32 zero-mean multi-octave noise, roughly unit range."""
    out = np.zeros((h, w, channels), np.float32)
    amplitude, cell = 1.0, cell_px
    for _ in range(octaves):
        out += amplitude * (value_noise(rng, h, w, max(cell, 1.0), channels) - 0.5)
        amplitude, cell = amplitude * 0.5, cell / 2.0
    return out


def to_uint8(img: np.ndarray) -> np.ndarray:
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def drapes(rng: np.random.Generator, h: int, w: int, texel_m: float, fold_contrast: float = 0.07,
           base_rgb: tuple[float, float, float] = (236.0, 236.0, 231.0)) -> np.ndarray:
    """White cloth hung in vertical folds: low contrast, almost no distinctive landmarks."""
    x_m = np.arange(w, dtype=np.float32) * texel_m
    profile = np.zeros(w, np.float32)
    for _ in range(4):
        wavelength = rng.uniform(0.12, 0.5)
        profile += rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * x_m / wavelength + rng.uniform(0, 2 * np.pi))
    profile += 2.0 * (value_noise(rng, 1, w, 0.3 / texel_m)[0, :, 0] - 0.5)
    profile /= max(float(np.abs(profile).max()), 1e-6)
    y = np.linspace(0.0, 1.0, h, dtype=np.float32)[:, None]
    folds = 1.0 + fold_contrast * profile[None, :] * (0.4 + 0.6 * y)   # folds deepen towards the hem
    light = 1.0 - 0.06 * y                                                  # lit from above
    weave = 1.0 + 0.01 * fractal_noise(rng, h, w, 0.02 / texel_m, 2)[..., 0]
    shade = folds * light * weave
    return to_uint8(shade[..., None] * np.array(base_rgb, np.float32))


def rich(rng: np.random.Generator, h: int, w: int, texel_m: float, density: float = 25.0) -> np.ndarray:
    """Colourful multi-scale texture with posters, discs and strokes: the easy case.

    ``density``: shapes per square metre (20 to 1500 in all); the ``varied`` preset draws it.
    """
    img = 128.0 + 150.0 * fractal_noise(rng, h, w, 0.5 / texel_m, 4, channels=3)
    img = to_uint8(img)
    n_shapes = int(np.clip(h * w * texel_m ** 2 * density, 20, 1500))
    for _ in range(n_shapes):
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        size = max(2, int(rng.uniform(0.03, 0.25) / texel_m))
        kind = rng.integers(0, 4)
        if kind == 0:
            cv2.rectangle(img, (x, y), (x + size, y + int(size * rng.uniform(0.5, 1.5))), colour, -1)
        elif kind == 1:
            cv2.circle(img, (x, y), size // 2, colour, -1, cv2.LINE_AA)
        elif kind == 2:
            x2, y2 = x + int(rng.integers(-2 * size, 2 * size)), y + int(rng.integers(-2 * size, 2 * size))
            cv2.line(img, (x, y), (x2, y2), colour, max(1, size // 8), cv2.LINE_AA)
        else:
            poster = to_uint8(128.0 + 300.0 * fractal_noise(rng, size, size, max(size / 4, 1.0), 3, channels=3))
            y1, x1 = min(h, y + size), min(w, x + size)
            img[y:y1, x:x1] = poster[: y1 - y, : x1 - x]
    return img


def plain(rng: np.random.Generator, h: int, w: int, texel_m: float, rgb: tuple[float, float, float],
          grain: float = 0.01, mottle: float = 0.02) -> np.ndarray:
    """A nearly uniform surface: faint grain and a slow mottle (``grain``, ``mottle``: relative)."""
    shade = (1.0 + mottle * fractal_noise(rng, h, w, 0.6 / texel_m, 2)[..., 0]
             + grain * fractal_noise(rng, h, w, 0.01 / texel_m, 1)[..., 0])
    return to_uint8(shade[..., None] * np.array(rgb, np.float32))


def carpet(rng: np.random.Generator, h: int, w: int, texel_m: float,
           rgb: tuple[float, float, float] = (200.0, 198.0, 192.0)) -> np.ndarray:
    """A light, finely speckled floor covering."""
    return plain(rng, h, w, texel_m, rgb, grain=0.05, mottle=0.05)


def ceiling(rng: np.random.Generator, h: int, w: int, texel_m: float) -> np.ndarray:
    """White ceiling tiles with thin grid lines and two rows of bright light panels."""
    img = plain(rng, h, w, texel_m, (228.0, 228.0, 226.0), grain=0.02, mottle=0.02)
    tile = max(2, int(round(0.6 / texel_m)))
    line = (205, 205, 203)
    for x in range(tile, w - 1, tile):
        cv2.line(img, (x, 0), (x, h - 1), line, 1)
    for y in range(tile, h - 1, tile):
        cv2.line(img, (0, y), (w - 1, y), line, 1)
    for cx in (w // 3, 2 * w // 3):
        for cy in range(tile, h - tile, 2 * tile):
            cv2.rectangle(img, (cx - tile // 2, cy), (cx + tile // 2, cy + tile), (252, 252, 250), -1)
    return img


def draw_toys(rng: np.random.Generator, img: np.ndarray, texel_m: float, count: int,
              region: tuple[float, float, float, float] = (0.05, 0.1, 0.95, 0.8)) -> None:
    """Draw ``count`` flat, brightly coloured toys (blocks, balls, rings, cars, stars) in place.

    ``region`` is (x0, y0, x1, y1) as fractions of the texture where toys may lie.
    """
    h, w = img.shape[:2]
    for _ in range(count):
        colour = TOY_COLOURS[rng.integers(0, len(TOY_COLOURS))] * rng.uniform(0.85, 1.05)
        cx = int(rng.uniform(region[0], region[2]) * w)
        cy = int(rng.uniform(region[1], region[3]) * h)
        draw_toy(rng, img, (cx, cy), rng.uniform(0.035, 0.07) / texel_m, colour, int(rng.integers(0, 5)))


def draw_toy(rng: np.random.Generator, img: np.ndarray, centre: tuple[int, int], size_px: float,
             colour: np.ndarray, kind: int) -> None:
    """One toy of ``kind`` (0 block, 1 ball, 2 ring, 3 car, 4 star) about ``size_px`` texels across."""
    c = tuple(float(v) for v in np.clip(colour, 0, 255))
    dark = tuple(float(v) for v in np.clip(colour * 0.55, 0, 255))
    light = tuple(float(v) for v in np.clip(colour * 1.25 + 25, 0, 255))
    cx, cy = centre
    s = max(2.0, size_px)
    if kind == 0:  # block, seen from above, with a lighter top face
        box = ((cx, cy), (s * 1.6, s * 1.6), float(rng.uniform(0, 90)))
        pts = cv2.boxPoints(box).astype(np.int32)
        cv2.fillConvexPoly(img, pts, dark, cv2.LINE_AA)
        inner = cv2.boxPoints(((cx - s * 0.1, cy - s * 0.1), (s * 1.25, s * 1.25), box[2])).astype(np.int32)
        cv2.fillConvexPoly(img, inner, c, cv2.LINE_AA)
        cv2.circle(img, (cx, cy), max(1, int(s * 0.25)), light, -1, cv2.LINE_AA)
    elif kind == 1:  # ball with a highlight
        r = int(s)
        cv2.circle(img, (cx, cy), r, dark, -1, cv2.LINE_AA)
        cv2.circle(img, (cx - r // 8, cy - r // 8), max(1, int(r * 0.85)), c, -1, cv2.LINE_AA)
        cv2.circle(img, (cx - r // 3, cy - r // 3), max(1, r // 4), light, -1, cv2.LINE_AA)
    elif kind == 2:  # stacking ring
        cv2.circle(img, (cx, cy), int(s), c, max(1, int(s * 0.45)), cv2.LINE_AA)
        cv2.circle(img, (cx, cy), int(s * 1.2), dark, max(1, int(s * 0.08)), cv2.LINE_AA)
    elif kind == 3:  # toy car: body, window, wheels
        angle = float(rng.uniform(0, 180))
        body = cv2.boxPoints(((cx, cy), (s * 2.4, s * 1.2), angle)).astype(np.int32)
        cv2.fillConvexPoly(img, body, c, cv2.LINE_AA)
        window = cv2.boxPoints(((cx, cy), (s * 1.0, s * 0.8), angle)).astype(np.int32)
        cv2.fillConvexPoly(img, window, (200.0, 225.0, 240.0), cv2.LINE_AA)
        for corner in body:
            wheel = (int((corner[0] * 3 + cx) / 4), int((corner[1] * 3 + cy) / 4))
            cv2.circle(img, wheel, max(1, int(s * 0.3)), (30.0, 30.0, 30.0), -1, cv2.LINE_AA)
    else:  # star
        phase = rng.uniform(0, 2 * np.pi)
        angles = phase + np.arange(10) * np.pi / 5
        radii = np.where(np.arange(10) % 2 == 0, s * 1.3, s * 0.55)
        pts = np.stack([cx + radii * np.cos(angles), cy + radii * np.sin(angles)], axis=1).astype(np.int32)
        cv2.fillPoly(img, [pts], c, cv2.LINE_AA)
        cv2.polylines(img, [pts], True, dark, max(1, int(s * 0.08)), cv2.LINE_AA)


def partner(rng: np.random.Generator, h: int, w: int, texel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The adult across the table, seen from the front: (h, w, 3) RGB and (h, w) alpha.

    The texture spans ``w * texel_m`` by ``h * texel_m`` metres; the head is at the top,
    the torso below, arms resting towards the table.
    """
    img = np.zeros((h, w, 3), np.uint8)
    alpha = np.zeros((h, w), np.uint8)
    m = 1.0 / texel_m  # texels per metre
    cx = w / 2.0
    shirt = np.array(rng.choice([[235, 235, 232], [90, 110, 150], [150, 60, 60], [70, 120, 90], [60, 60, 65],
                                 [200, 170, 120]]), np.float32) * rng.uniform(0.9, 1.05)
    skin = SKIN_TONES[rng.integers(0, len(SKIN_TONES))] * rng.uniform(0.95, 1.05)
    hair = np.array(rng.choice([[40, 28, 20], [90, 60, 30], [160, 120, 60], [20, 20, 20]]), np.float32)
    head_y, head_r = 0.14 * m, 0.115 * m
    shoulder_y = head_y + 0.21 * m

    def fill(mask: np.ndarray, colour: np.ndarray, shade_cell_m: float = 0.15, contrast: float = 0.15) -> None:
        tone = 1.0 + contrast * fractal_noise(rng, h, w, shade_cell_m * m, 2)[..., 0]
        layer = to_uint8(tone[..., None] * colour)
        img[mask > 0] = layer[mask > 0]
        alpha[mask > 0] = 255

    def pts(*xy: tuple[float, float]) -> np.ndarray:
        return np.array([(cx + x * m, y) for x, y in xy]).astype(np.int32)

    arms = np.zeros((h, w), np.uint8)
    for side in (-1, 1):  # upper arms hanging down at the sides, forearms towards the table
        cv2.fillConvexPoly(arms, pts((side * 0.15, shoulder_y + 0.02 * m), (side * 0.24, shoulder_y + 0.06 * m),
                                     (side * 0.27, h), (side * 0.16, h)), 255, cv2.LINE_AA)
    fill(arms, shirt * 0.88, 0.1, 0.15)
    torso = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(torso, pts((-0.17, shoulder_y), (0.17, shoulder_y), (0.19, h), (-0.19, h)), 255, cv2.LINE_AA)
    cv2.ellipse(torso, (int(cx), int(shoulder_y + 0.03 * m)), (int(0.2 * m), int(0.05 * m)), 0, 180, 360, 255, -1)
    fill(torso, shirt, 0.12, 0.12)
    for side in (-1, 1):  # where the arms meet the body
        cv2.line(img, tuple(pts((side * 0.165, shoulder_y + 0.08 * m))[0]), tuple(pts((side * 0.185, h))[0]),
                 tuple(float(v) for v in shirt * 0.7), max(1, int(0.008 * m)), cv2.LINE_AA)
    neck = np.zeros((h, w), np.uint8)
    cv2.rectangle(neck, (int(cx - 0.045 * m), int(head_y)), (int(cx + 0.045 * m), int(shoulder_y + 0.01 * m)), 255, -1)
    fill(neck, skin * 0.9, 0.1, 0.05)
    collar = pts((-0.06, shoulder_y - 0.01 * m), (0.06, shoulder_y - 0.01 * m), (0.0, shoulder_y + 0.07 * m))
    cv2.fillConvexPoly(img, collar, tuple(float(v) for v in skin * 0.9), cv2.LINE_AA)  # open collar
    hair_mask = np.zeros((h, w), np.uint8)
    cv2.ellipse(hair_mask, (int(cx), int(head_y - head_r * 0.1)), (int(head_r * 0.9), int(head_r * 1.02)),
                0, 0, 360, 255, -1, cv2.LINE_AA)
    fill(hair_mask, hair, 0.03, 0.25)
    face = np.zeros((h, w), np.uint8)
    cv2.ellipse(face, (int(cx), int(head_y + head_r * 0.08)), (int(head_r * 0.78), int(head_r * 0.9)), 0, 0, 360,
                255, -1, cv2.LINE_AA)
    cv2.rectangle(face, (0, 0), (w - 1, int(head_y - head_r * 0.35)), 0, -1)  # hairline
    fill(face, skin, 0.1, 0.06)
    for side in (-1, 1):  # eyes and brows
        ex, ey = int(cx + side * head_r * 0.35), int(head_y + head_r * 0.05)
        cv2.ellipse(img, (ex, ey), (max(1, int(head_r * 0.14)), max(1, int(head_r * 0.07))), 0, 0, 360,
                    (245, 245, 245), -1, cv2.LINE_AA)
        cv2.circle(img, (ex, ey), max(1, int(head_r * 0.06)), (40, 30, 25), -1, cv2.LINE_AA)
        brow = ((ex - int(head_r * 0.15), ey - int(head_r * 0.18)), (ex + int(head_r * 0.15), ey - int(head_r * 0.2)))
        cv2.line(img, *brow, tuple(float(v) for v in hair), max(1, int(head_r * 0.05)), cv2.LINE_AA)
    cv2.ellipse(img, (int(cx), int(head_y + head_r * 0.55)), (max(1, int(head_r * 0.3)), max(1, int(head_r * 0.1))),
                0, 0, 180, (150.0, 70.0, 70.0), max(1, int(head_r * 0.05)), cv2.LINE_AA)
    return img, alpha
