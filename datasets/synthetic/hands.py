"""Hands: skin-toned, textured cut-outs that move in the image on their own.

The wearer's hands enter from the bottom edge (left hand from the left, right from the
right), the partner's from the top; they move between a few places, hold still, carry
toys, and leave again. Some come close to the camera and cover a large part of the frame.
The tracks are 2D: a pose is a similarity per frame. With ``hand_anchor=screen`` the hands
live in screen space, so their optical flow is their own motion, whatever the head does
(as if glued to the camera); with ``hand_anchor=body`` (``body``) the same poses place
hands in a reference view of the wearer's torso or of the world, so a head turn moves
them as it moves the world.

Convention: poses use normalised image coordinates (``x / width``, ``y / height``, with
(0, 0) the top-left corner of the image and (1, 1) the bottom-right), the angle in radians
(positive turns the sprite clockwise on screen, y being down), and the scale as the
hand's length (fingertips to the bottom of the sprite) over the image height.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hmbench_datasets.synthetic import textures
from hmbench_datasets.synthetic.motion import minimum_jerk, smooth_noise

# Sprite variants: (owner, side, holds_toy).
VARIANTS = (("wearer", "left", False), ("wearer", "right", False), ("wearer", "left", True),
            ("wearer", "right", True), ("partner", "left", False), ("partner", "right", True))
_SLOT_MEAN_GAP_S = (2.5, 7.0, 14.0, 20.0)     # mean pause between a slot's visits
_HOLD_S = (0.2, 2.0)
_MOVE_S = (0.35, 1.3)


@dataclass(frozen=True)
class Sprite:
    """A hand texture: (h, w, 3) uint8 RGB, (h, w) uint8 alpha, and its anchor texel (x, y).

    The hand points up (fingers at the top row); the forearm runs out of the bottom edge.
    """

    texture: np.ndarray
    alpha: np.ndarray
    anchor_px: tuple[float, float]


@dataclass(frozen=True)
class HandTracks:
    """Where every hand slot is at every frame.

    Attributes:
        visible: (N, S) bool, slot ``s`` shows a hand at frame ``n``.
        pose: (N, S, 4) float64 x, y (normalised), angle (rad), scale (hand length / image height).
        variant: (N, S) int index into ``VARIANTS`` (and the sequence's sprites).
    """

    visible: np.ndarray
    pose: np.ndarray
    variant: np.ndarray


def make_sprites(rng: np.random.Generator, height_px: int) -> list[Sprite]:
    """One sprite per entry of ``VARIANTS``, ``height_px`` texels tall (the hand's full length).

    The wearer's two hands share a skin tone, the partner's another.
    """
    wearer_skin = textures.SKIN_TONES[rng.integers(0, len(textures.SKIN_TONES))]
    partner_skin = textures.SKIN_TONES[rng.integers(0, len(textures.SKIN_TONES))]
    sleeves = [np.array(rng.choice(textures.TOY_COLOURS), np.float32) * 0.8 + 30,
               np.array([70.0, 80.0, 110.0]) * rng.uniform(0.7, 1.3)]
    out = []
    for owner, side, holds_toy in VARIANTS:
        skin = (wearer_skin if owner == "wearer" else partner_skin) * rng.uniform(0.95, 1.05)
        sleeve = sleeves[0] if owner == "wearer" else sleeves[1]
        out.append(_draw_hand(rng, height_px, skin, sleeve, side == "left", holds_toy))
    return out


def sprite_homography(sprite: Sprite, pose: np.ndarray, width: int, height: int) -> np.ndarray:
    """(3, 3) sprite texel -> image pixel (at ``width x height``) for one pose row."""
    return sprite_homographies([sprite], np.zeros(1, np.int64), np.asarray(pose, np.float64)[None], width, height)[0]


def sprite_homographies(sprites: list[Sprite], variant: np.ndarray, pose: np.ndarray, width: int,
                        height: int) -> np.ndarray:
    """(K, 3, 3) sprite texel -> image pixel (at ``width x height``) of K hands at once.

    Args:
        sprites: the sequence's sprites; variant: (K,) int index into them.
        pose: (K, 4) pose rows (``HandTracks.pose``).
    """
    th = np.array([sprite.texture.shape[0] for sprite in sprites])[variant]
    ax, ay = np.array([sprite.anchor_px for sprite in sprites], dtype=np.float64)[variant].T
    x, y, angle, scale = (np.ascontiguousarray(column) for column in pose.T)
    s = scale * height / th
    c, si = np.cos(angle) * s, np.sin(angle) * s
    tx, ty = x * width - 0.5, y * height - 0.5
    out = np.zeros((len(variant), 3, 3))
    out[:, 0, 0], out[:, 0, 1], out[:, 0, 2] = c, -si, tx - (c * ax - si * ay)
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2] = si, c, ty - (si * ax + c * ay)
    out[:, 2, 2] = 1.0
    return out


def simulate_tracks(n_frames: int, fps: float, rng: np.random.Generator, slots: int,
                    scale: float = 1.0, speed: float = 1.0, exit_margin: float = 0.0) -> HandTracks:
    """Visits of up to ``slots`` hands over ``n_frames`` frames.

    Args:
        rng: the sequence's hand stream (only ever read forwards, so longer sequences extend
            shorter ones).
        slots: most hands in view at once (0 to 4).
        scale: size multiplier. speed: speed multiplier (> 0).
        exit_margin: visits start and end this much (in image heights) further beyond the
            image edge than the fingertips' just leaving it; the same draws whatever it is
            (``body`` anchors hands outside the camera's view, which may look further).
    """
    visible = np.zeros((n_frames, slots), bool)
    pose = np.zeros((n_frames, slots, 4))
    variant = np.zeros((n_frames, slots), np.int64)
    duration = n_frames / fps
    for slot in range(slots):
        slot_rng = np.random.default_rng(rng.integers(0, 2**63))
        jitter = smooth_noise(slot_rng, n_frames, 3, 0.25 * fps) * np.array([0.004, 0.004, 0.02])
        time = slot_rng.exponential(_SLOT_MEAN_GAP_S[slot])
        while time < duration:
            times, poses, kind = _visit(slot_rng, scale, speed, exit_margin)
            i0 = int(np.ceil(time * fps))
            i1 = min(n_frames, int(np.floor((time + times[-1]) * fps)) + 1)
            if i1 > i0:
                t = np.arange(i0, i1) / fps - time
                pose[i0:i1, slot] = _interpolate(times, poses, t)
                pose[i0:i1, slot, :3] += jitter[i0:i1]
                visible[i0:i1, slot] = True
                variant[i0:i1, slot] = kind
            time += times[-1] + slot_rng.exponential(_SLOT_MEAN_GAP_S[slot])
    return HandTracks(visible=visible, pose=pose, variant=variant)


def _visit(rng: np.random.Generator, scale: float, speed: float,
           exit_margin: float = 0.0) -> tuple[np.ndarray, np.ndarray, int]:
    """One visit: key times (s) and poses (K, 4) from off-screen, through the image, back out."""
    from_top = rng.random() < 0.15
    left = rng.random() < 0.5
    holds_toy = rng.random() < 0.35
    if from_top:
        kind = 4 if not holds_toy else 5
    else:
        kind = (0 if left else 1) + (2 if holds_toy else 0)
    size = scale * (rng.uniform(1.4, 2.2) if rng.random() < 0.15 else rng.uniform(0.45, 0.95))
    side = -1.0 if left else 1.0
    # Angle 0 points the fingers up; tilt the fingers towards the image's middle.
    tilt = side * rng.uniform(0.1, 0.5)
    base_angle = np.pi + tilt if from_top else -tilt
    n_stops = int(rng.integers(1, 5))
    stops = []
    for _ in range(n_stops):
        x = float(np.clip(0.5 + side * rng.uniform(-0.1, 0.38), 0.08, 0.92))
        # The palm stays low enough (or high enough, from the top) that the forearm leaves the frame.
        reach = min(0.55, 0.5 * size)
        y = rng.uniform(0.0, reach) if from_top else rng.uniform(1.0 - reach, 1.0)
        stops.append([x, y, base_angle + rng.normal(0.0, 0.2), size * rng.uniform(0.92, 1.08)])
    first, last = stops[0], stops[-1]
    outside = -0.45 * size if from_top else 1.0 + 0.45 * size  # fingertips just out of view
    if exit_margin:
        outside += -exit_margin if from_top else exit_margin
    enter = [first[0] + side * rng.uniform(0.0, 0.15), outside, first[2], first[3]]
    leave = [last[0] + side * rng.uniform(0.0, 0.2), outside, last[2], last[3]]
    keys = [enter]
    times = [0.0]
    for stop in stops:
        times.append(times[-1] + rng.uniform(*_MOVE_S) / speed)
        keys.append(stop)
        times.append(times[-1] + rng.uniform(*_HOLD_S))
        keys.append(stop)
    times.append(times[-1] + rng.uniform(*_MOVE_S) / speed)
    keys.append(leave)
    return np.array(times), np.array(keys), kind


def _interpolate(times: np.ndarray, keys: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(len(t), 4) poses: minimum-jerk moves between consecutive key poses."""
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    s = minimum_jerk((t - times[k]) / np.maximum(times[k + 1] - times[k], 1e-9))[:, None]
    return keys[k] + (keys[k + 1] - keys[k]) * s


def _draw_hand(rng: np.random.Generator, height: int, skin: np.ndarray, sleeve: np.ndarray,
               left: bool, holds_toy: bool) -> Sprite:
    """A hand with forearm and sleeve, fingers up, thumb towards the body's midline."""
    h = max(16, int(height))
    w = max(8, int(round(h * 0.62)))
    u = h / 100.0  # drawing unit: 1/100 of the sprite's height
    mask = np.zeros((h, w), np.uint8)
    cx = w / 2.0
    palm_y = 42 * u
    # Forearm down to the bottom edge, palm, four fingers and the thumb.
    cv2.fillConvexPoly(mask, np.array([[cx - 10 * u, palm_y], [cx + 10 * u, palm_y], [cx + 12 * u, h],
                                       [cx - 12 * u, h]]).astype(np.int32), 255, cv2.LINE_AA)
    cv2.ellipse(mask, (int(cx), int(palm_y)), (int(14 * u), int(13 * u)), 0, 0, 360, 255, -1, cv2.LINE_AA)
    spread = rng.uniform(0.6, 1.4)
    for i, length in enumerate((19, 23, 22, 17)):
        fx = cx + (-9 + 6 * i) * u
        tip = (fx + (-4.5 + 3 * i) * u * spread, palm_y - 10 * u - length * u * rng.uniform(0.85, 1.05))
        cv2.line(mask, (int(fx), int(palm_y - 6 * u)), (int(tip[0]), int(tip[1])), 255, max(1, int(6.5 * u)),
                 cv2.LINE_AA)
    thumb_side = 1.0 if left else -1.0
    cv2.line(mask, (int(cx + thumb_side * 10 * u), int(palm_y + 4 * u)),
             (int(cx + thumb_side * 24 * u), int(palm_y - 10 * u)), 255, max(1, int(7 * u)), cv2.LINE_AA)
    tone = 1.0 + 0.08 * textures.fractal_noise(rng, h, w, 12 * u, 3)[..., 0]
    edge = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (0, 0), max(0.5, 4 * u))
    shading = (0.78 + 0.22 * edge) * tone
    img = textures.to_uint8(shading[..., None] * skin)
    crease = tuple(float(v) for v in skin * 0.86)
    for dy, half_width in ((-1, 10), (5, 8)):  # two faint, gently curved palm creases
        cv2.ellipse(img, (int(cx), int(palm_y + (dy + 3) * u)), (int(half_width * u), int(3 * u)), 0, 200, 340,
                    crease, max(1, int(0.7 * u)), cv2.LINE_AA)
    sleeve_top = int(72 * u)
    sleeve_img = textures.to_uint8((1.0 + 0.15 * textures.fractal_noise(rng, h, w, 6 * u, 2)) * sleeve)
    img[sleeve_top:] = sleeve_img[sleeve_top:]
    cv2.line(img, (0, sleeve_top), (w - 1, sleeve_top), tuple(float(v) for v in sleeve * 0.6), max(1, int(1.5 * u)))
    if holds_toy:
        colour = textures.TOY_COLOURS[rng.integers(0, len(textures.TOY_COLOURS))]
        centre = (int(cx + rng.uniform(-6, 6) * u), int(palm_y - 18 * u))
        toy = np.zeros_like(img)
        textures.draw_toy(rng, toy, centre, rng.uniform(8, 13) * u, colour, int(rng.integers(0, 3)))
        toy_mask = toy.max(axis=2) > 0
        img[toy_mask] = toy[toy_mask]
        mask[toy_mask] = 255
    img[mask == 0] = 0
    return Sprite(texture=img, alpha=mask, anchor_px=(cx, palm_y))
