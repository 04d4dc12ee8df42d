"""Per-sequence settings of the ``varied`` preset (``vary=1``): every sequence its own camera,
imaging, scene, textures and head-motion statistics.

Networks trained on one camera, one look and one motion statistic fail on real footage;
drawing these per sequence (domain randomisation) makes them vary within the training
data. Each sequence draws from a random stream of its own (``sequence``'s ``_VARY``), always
the same values in the same order, so pinning one field (``SyntheticConfig.pinned``) or
switching an effect off leaves the other draws unchanged.

Surfaces can carry posters cut from real photographs: the sample photos matplotlib ships
(``sample_photos``). Their SHA-256s are part of the dataset's fingerprint, so a matplotlib
with other photos cannot silently change the data; without them the textures are
procedural only (and the fingerprint says so).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import cv2
import numpy as np

from hmbench_datasets.synthetic.config import SyntheticConfig

# Ranges drawn per sequence (uniform unless noted).
FOV_DEG = (50.0, 120.0)
NOISE_SIGMA = (0.5, 6.0)            # sensor-noise sigma, 8-bit levels
JPEG_QUALITY = (25.0, 95.0)         # base JPEG quality
GAIN_AMPLITUDE = (0.0, 0.35)        # log-gain amplitude of auto-exposure changes
EXPOSURE_FRACTION = (0.1, 0.9)      # shutter open time / frame interval (motion blur length)
TOYS = (0, 20)                      # inclusive
PARTNER_PROB = 0.7
HAND_COUNT = (0, 3)                 # inclusive
HAND_SCALE = (0.6, 1.6)             # log-uniform
HAND_SPEED = (0.5, 2.0)             # log-uniform
SPEED_SCALE = (0.4, 1.5)            # gaze-shift peak speeds, log-uniform
FIXATION_SCALE = (0.5, 2.0)         # fixation durations, log-uniform
BODY_ANCHOR_PROB = 0.85             # hands anchored to the body (else to the screen: the stress case)
# Surface looks: one for all surfaces, or "mixed" (each surface its own of the first four).
STYLES = ("lab", "textured", "blank", "tinted", "mixed")
STYLE_PROBS = (0.2, 0.2, 0.15, 0.2, 0.25)
SHAPE_DENSITY = (2.0, 12.0)         # shapes per square metre on textured surfaces, log-uniform
PHOTO_PROB = 0.4                    # a sequence puts photo posters on some surfaces
PHOTO_SURFACE_PROB = 0.5            # ... on each surface with this probability (at least one)
SURFACES = ("wall-front", "wall-back", "wall-left", "wall-right", "floor", "ceiling", "table")
# matplotlib's sample photographs (mpl-data/sample_data), used where present.
PHOTO_FILES = ("grace_hopper.jpg", "Minduka_Present_Blue_Pack.png")


@dataclass(frozen=True)
class Photo:
    """A sample photograph: its file name, the SHA-256 of its bytes, its (h, w, 3) uint8 RGB pixels."""

    name: str
    sha256: str
    rgb: np.ndarray


@dataclass(frozen=True)
class Look:
    """How one sequence's surfaces are textured (``scene.build_planes``).

    Attributes:
        styles: surface name -> ``lab``, ``textured``, ``blank`` or ``tinted``.
        tint_rgb: (3,) base colour of ``tinted`` surfaces (coloured drapes and table).
        fold_contrast: depth of the drapes' folds on ``tinted`` walls.
        shape_density: shapes per square metre on ``textured`` surfaces (the preset: 25).
        photo_surfaces: surfaces that get posters cut from ``photos``.
        photos: the photographs available (empty: procedural textures only).
    """

    styles: dict[str, str]
    tint_rgb: tuple[float, float, float]
    fold_contrast: float
    shape_density: float
    photo_surfaces: frozenset[str]
    photos: tuple[Photo, ...]


@dataclass(frozen=True)
class Variation:
    """One sequence's drawn settings (after pins and switches, see ``draw``)."""

    fov_deg: float
    noise_sigma: float
    jpeg_quality: float
    gain_amplitude: float
    exposure_fraction: float
    toys: int
    partner: bool
    hand_count: int
    hand_scale: float
    hand_speed: float
    hand_anchor: str
    speed_scale: float
    fixation_scale: float
    look: Look

    def summary(self) -> dict:
        """The drawn values as plain numbers and names (for inspection and tests)."""
        return {
            "fov_deg": self.fov_deg, "noise_sigma": self.noise_sigma, "jpeg_quality": self.jpeg_quality,
            "gain_amplitude": self.gain_amplitude, "exposure_fraction": self.exposure_fraction,
            "toys": self.toys, "partner": self.partner, "hand_count": self.hand_count,
            "hand_scale": self.hand_scale, "hand_speed": self.hand_speed, "hand_anchor": self.hand_anchor,
            "speed_scale": self.speed_scale,
            "fixation_scale": self.fixation_scale, "styles": dict(self.look.styles),
            "photo_surfaces": sorted(self.look.photo_surfaces),
        }


def draw(cfg: SyntheticConfig, seed_seq: np.random.SeedSequence) -> Variation:
    """The settings of one sequence, from its own stream ``seed_seq``.

    Every value is drawn whatever the configuration; then the fields in ``cfg.pinned`` take
    the configuration's value, and ``cfg.partner``/``cfg.hands`` off remove the partner/hands.
    """
    rng = np.random.default_rng(seed_seq)
    fov = float(rng.uniform(*FOV_DEG))
    sigma = float(rng.uniform(*NOISE_SIGMA))
    quality = float(rng.uniform(*JPEG_QUALITY))
    gain = float(rng.uniform(*GAIN_AMPLITUDE))
    fraction = float(rng.uniform(*EXPOSURE_FRACTION))
    toys = int(rng.integers(TOYS[0], TOYS[1] + 1))
    partner = bool(rng.random() < PARTNER_PROB)
    hand_count = int(rng.integers(HAND_COUNT[0], HAND_COUNT[1] + 1))
    hand_scale = _log_uniform(rng, HAND_SCALE)
    hand_speed = _log_uniform(rng, HAND_SPEED)
    speed_scale = _log_uniform(rng, SPEED_SCALE)
    fixation_scale = _log_uniform(rng, FIXATION_SCALE)
    style = STYLES[int(rng.choice(len(STYLES), p=STYLE_PROBS))]
    mixed = [STYLES[int(k)] for k in rng.integers(0, 4, len(SURFACES))]
    styles = dict(zip(SURFACES, mixed if style == "mixed" else [style] * len(SURFACES)))
    red, green, blue = (float(v) for v in 250.0 * rng.uniform(0.5, 1.0, 3))
    tint = (red, green, blue)
    fold_contrast = float(rng.uniform(0.04, 0.2))
    shape_density = _log_uniform(rng, SHAPE_DENSITY)
    with_photos = bool(rng.random() < PHOTO_PROB)
    on_surface = rng.random(len(SURFACES)) < PHOTO_SURFACE_PROB
    on_surface[int(rng.integers(0, len(SURFACES)))] = True
    # Drawn after the others (a later addition), so the earlier draws are what they were.
    hand_anchor = "body" if rng.random() < BODY_ANCHOR_PROB else "screen"
    photos = sample_photos()
    photo_surfaces = frozenset(s for s, on in zip(SURFACES, on_surface) if on) if with_photos and photos \
        else frozenset()
    values: dict[str, Any] = {"fov_deg": fov, "toys": toys, "partner": partner, "hand_count": hand_count,
              "hand_scale": hand_scale, "hand_speed": hand_speed, "hand_anchor": hand_anchor}
    for name in cfg.pinned:
        values[name] = getattr(cfg, name)
    if not cfg.partner:
        values["partner"] = False
    if not cfg.hands:
        values["hand_count"] = 0
    return Variation(noise_sigma=sigma, jpeg_quality=quality, gain_amplitude=gain, exposure_fraction=fraction,
                     speed_scale=speed_scale, fixation_scale=fixation_scale,
                     look=Look(styles, tint, fold_contrast, shape_density, photo_surfaces, photos), **values)


def _log_uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(np.exp(rng.uniform(np.log(bounds[0]), np.log(bounds[1]))))


@lru_cache(maxsize=1)
def sample_photos() -> tuple[Photo, ...]:
    """The sample photographs of ``PHOTO_FILES`` that the installed matplotlib ships (maybe none)."""
    try:
        from matplotlib import cbook
    except ImportError:
        return ()
    out = []
    for name in PHOTO_FILES:
        try:
            path = cbook.get_sample_data(name, asfileobj=False)
            data = open(path, "rb").read()
        except (OSError, ValueError):
            continue
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None or min(bgr.shape[:2]) < 16:
            continue
        rgb = np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        rgb.setflags(write=False)
        out.append(Photo(name, hashlib.sha256(data).hexdigest(), rgb))
    return tuple(out)


def photos_fingerprint() -> list[dict[str, str]] | str:
    """What photographs textures may use, for the dataset's fingerprint."""
    photos = sample_photos()
    if not photos:
        return "none found: procedural textures only"
    return [{"file": p.name, "sha256": p.sha256} for p in photos]


def paste_photos(rng: np.random.Generator, img: np.ndarray, texel_m: float, photos: tuple[Photo, ...],
                 size_m: tuple[float, float], count: tuple[int, int]) -> None:
    """Paste ``count`` (inclusive range) posters, crops of random ``photos``, onto ``img`` in place.

    Each poster is ``size_m`` (range, metres) wide, cut from a random part of a photo (half
    to all of each side), maybe mirrored, at a random place.
    """
    h, w = img.shape[:2]
    for _ in range(int(rng.integers(count[0], count[1] + 1))):
        photo = photos[int(rng.integers(0, len(photos)))].rgb
        ph, pw = photo.shape[:2]
        ch, cw = int(ph * rng.uniform(0.5, 1.0)), int(pw * rng.uniform(0.5, 1.0))
        y0, x0 = int(rng.integers(0, ph - ch + 1)), int(rng.integers(0, pw - cw + 1))
        crop = photo[y0:y0 + ch, x0:x0 + cw]
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        width_px = max(2, int(round(rng.uniform(*size_m) / texel_m)))
        height_px = max(2, int(round(width_px * ch / cw)))
        if width_px >= w or height_px >= h:
            continue
        shrink = width_px < cw
        poster = cv2.resize(np.ascontiguousarray(crop), (width_px, height_px),
                            interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        x, y = int(rng.integers(0, w - width_px + 1)), int(rng.integers(0, h - height_px + 1))
        img[y:y + height_px, x:x + width_px] = poster
