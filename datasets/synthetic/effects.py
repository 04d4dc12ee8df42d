"""Imaging effects of a cheap head camera: motion blur, auto-exposure, sensor noise, JPEG.

The per-frame parameters are drawn once per sequence (``simulate_effects``) so any frame
can be rendered alone and always looks the same. Effects change the pixels, never the
ground truth: flow and speed still describe the scene between the two frame times.

Applied in the camera's order: blur (during the exposure), exposure gain, noise, JPEG.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import simplejpeg

from hmbench_datasets.synthetic.motion import smooth_noise

EXPOSURE_FRACTION = 0.5   # shutter open for half the frame interval
NOISE_SIGMA = (1.5, 3.0)  # range of a sequence's sensor-noise sigma, 8-bit levels
JPEG_BASE_QUALITY = (55.0, 85.0)  # range of a sequence's base JPEG quality
GAIN_AMPLITUDE = 0.15     # log-gain amplitude of the auto-exposure changes
_GAMMA = 2.2
_LINEAR = (np.arange(256) / 255.0) ** _GAMMA


@dataclass(frozen=True)
class EffectParams:
    """Per-frame imaging parameters of one sequence (each None when that effect is off).

    Attributes:
        blur_norm: (N, 2) float64 image motion of the optical centre during the exposure,
            in normalised image coordinates (pixels / focal length).
        gain: (N,) float64 exposure gain in linear light.
        exposure_lut: (N, 256) uint8 per-frame look-up table of that gain on 8-bit values.
        noise_sigma: standard deviation of the sensor noise, 8-bit levels.
        noise_offset: (N, 2) float64 in [0, 1): where each frame's noise is cut from the pool.
        jpeg_quality: (N,) int64 JPEG quality, 0-100.
    """

    blur_norm: np.ndarray | None
    gain: np.ndarray | None
    exposure_lut: np.ndarray | None
    noise_sigma: float | None
    noise_offset: np.ndarray | None
    jpeg_quality: np.ndarray | None


def simulate_effects(orientations: np.ndarray, fps: float, rng: np.random.Generator, blur: bool,
                     exposure: bool, noise: bool, compression: bool,
                     noise_sigma: tuple[float, float] = NOISE_SIGMA,
                     jpeg_quality: tuple[float, float] = JPEG_BASE_QUALITY,
                     gain_amplitude: float = GAIN_AMPLITUDE,
                     exposure_fraction: float = EXPOSURE_FRACTION) -> EffectParams:
    """Draw the effect parameters of a sequence.

    Args:
        orientations: (N, 3, 3) camera-to-world rotations (blur follows the head's rotation).
        rng: the sequence's effects stream. Every stream is drawn whether or not the
            effect is on, so switching one effect off leaves the others unchanged.
        noise_sigma: (low, high) range the sensor-noise sigma (8-bit levels) is drawn from;
            equal ends fix it.
        jpeg_quality: (low, high) range of the sequence's base JPEG quality; each frame
            varies around it (sd 4), clipped to 20-95.
        gain_amplitude: log exposure gain = amplitude x unit smooth noise (0: constant gain).
        exposure_fraction: shutter open time over the frame interval (scales the blur).
        The defaults are the ``lab``, ``textured`` and ``blank`` presets' constants.
    """
    n = len(orientations)
    gain_noise = smooth_noise(rng, n, 1, 4.0 * fps)[:, 0]
    sigma = float(rng.uniform(*noise_sigma))
    offsets = rng.random((n, 2))
    base_quality = rng.uniform(*jpeg_quality)
    quality = np.clip(np.rint(base_quality + rng.normal(0.0, 4.0, n)), 20, 95).astype(np.int64)
    gain = np.exp(gain_amplitude * gain_noise)
    return EffectParams(
        blur_norm=_blur_vectors(orientations, exposure_fraction) if blur else None,
        gain=gain if exposure else None,
        exposure_lut=_exposure_luts(gain) if exposure else None,
        noise_sigma=sigma if noise else None,
        noise_offset=offsets if noise else None,
        jpeg_quality=quality if compression else None,
    )


@dataclass(frozen=True)
class NoisePool:
    """Gaussian sensor noise that frames cut their noise from, at one resolution (``noise_pool``).

    Attributes:
        plus, minus: (2H, 2W, 3) uint8 positive and negative parts of the rounded noise:
            adding one and subtracting the other, each saturating, is ``clip(x + noise)``
            in two cheap uint8 operations.
        cuts: (N, 2) int64 top-left corner (row, column) of each frame's (H, W) cut.
    """

    plus: np.ndarray
    minus: np.ndarray
    cuts: np.ndarray


def noise_pool(sigma: float, width: int, height: int, rng: np.random.Generator,
               offsets: np.ndarray) -> NoisePool:
    """Gaussian noise (``sigma`` levels) that frames cut their noise from, 2H x 2W pixels.

    Args:
        offsets: (N, 2) float64 in [0, 1), ``EffectParams.noise_offset``: where each frame's
            noise is cut from the pool.
    """
    noise = np.rint(rng.standard_normal((2 * height, 2 * width, 3)) * sigma)
    plus, minus = np.clip(noise, 0, 255).astype(np.uint8), np.clip(-noise, 0, 255).astype(np.uint8)
    cuts = (offsets * (plus.shape[0] - height, plus.shape[1] - width)).astype(int)
    return NoisePool(plus, minus, cuts)


def apply_effects(image: np.ndarray, frame: int, params: EffectParams, focal_px: float,
                  pool: NoisePool | None) -> np.ndarray:
    """The frame as the camera records it.

    Args:
        image: (H, W, 3) uint8 RGB, the sharp rendered frame.
        frame: frame index into ``params``.
        focal_px: focal length at this resolution (scales the blur).
        pool: ``noise_pool`` at this resolution (needed when noise is on).
    """
    out = image
    if params.blur_norm is not None:
        out = _motion_blur(out, params.blur_norm[frame] * focal_px)
    h, w = out.shape[:2]
    if params.exposure_lut is not None:
        # One table for every channel: applied to the rows as one channel, to the same values.
        out = cv2.LUT(out.reshape(h, -1), params.exposure_lut[frame]).reshape(h, w, 3)
    if params.noise_offset is not None and pool is not None:
        oy, ox = pool.cuts[frame].tolist()
        out = cv2.subtract(cv2.add(out, pool.plus[oy:oy + h, ox:ox + w]), pool.minus[oy:oy + h, ox:ox + w])
    if params.jpeg_quality is not None:
        bgr = cv2.cvtColor(out, cv2.COLOR_RGB2BGR)
        ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(params.jpeg_quality[frame])])
        out = decode_jpeg_rgb(data)
    return out


def decode_jpeg_rgb(data: np.ndarray) -> np.ndarray:
    """(K,) uint8 JPEG bytes -> (H, W, 3) uint8 RGB: the pixels ``cv2.imdecode`` gives, in half
    its time (both are libjpeg-turbo with accurate DCT and smooth chroma upsampling; the
    synthetic tests check that they agree, since a decoder that differed would change the
    dataset under an unchanged fingerprint)."""
    return simplejpeg.decode_jpeg(data, colorspace="RGB", fastdct=False, fastupsample=False)


def _exposure_luts(gain: np.ndarray) -> np.ndarray:
    """(N, 256) uint8: each 8-bit level after a linear-light gain of ``gain`` (N,), re-encoded."""
    return np.rint(255.0 * np.clip(_LINEAR[None] * gain[:, None], 0.0, 1.0) ** (1.0 / _GAMMA)).astype(np.uint8)


def _blur_vectors(orientations: np.ndarray, exposure_fraction: float = EXPOSURE_FRACTION) -> np.ndarray:
    """(N, 2) motion of the optical centre during each exposure (central difference of frames)."""
    n = len(orientations)
    prev = orientations[np.maximum(np.arange(n) - 1, 0)]
    nxt = orientations[np.minimum(np.arange(n) + 1, n - 1)]
    span = np.minimum(np.arange(n) + 1, n - 1) - np.maximum(np.arange(n) - 1, 0)
    # Where the direction seen at the centre of the earlier frame appears in the later one.
    d = np.einsum("nji,nj->ni", nxt, prev[:, :, 2])  # R_next^T (R_prev e_z)
    xy = d[:, :2] / np.maximum(d[:, 2:3], 1e-6)
    return xy * (exposure_fraction / np.maximum(span, 1))[:, None]


def _motion_blur(image: np.ndarray, vector_px: np.ndarray) -> np.ndarray:
    """Average the image along a line of ``vector_px`` (dx, dy) pixels (a linear shutter smear)."""
    length = float(np.hypot(*vector_px))
    if length < 0.5:
        return image
    over = 4
    half = int(np.ceil(length / 2.0)) + 1
    size = 2 * half + 1
    canvas = np.zeros((size * over, size * over), np.float32)
    c = (size * over - 1) / 2.0
    dx, dy = vector_px * over / 2.0
    cv2.line(canvas, (int(round((c - dx) * 16)), int(round((c - dy) * 16))),
             (int(round((c + dx) * 16)), int(round((c + dy) * 16))), 1.0, over, cv2.LINE_AA, 4)
    kernel: np.ndarray = cv2.resize(canvas, (size, size), interpolation=cv2.INTER_AREA)  # float32
    kernel /= kernel.sum()
    # Only the rows and columns the line crosses: a smear of mostly one direction then
    # costs a few rows of taps, not a square of them.
    x, y, w, h = cv2.boundingRect((kernel > 0).astype(np.uint8))
    # filter2D(src, ddepth, kernel, dst, anchor, delta, borderType), positionally: quicker.
    return cv2.filter2D(image, -1, kernel[y:y + h, x:x + w], None, (half - x, half - y), 0.0, cv2.BORDER_REFLECT)
