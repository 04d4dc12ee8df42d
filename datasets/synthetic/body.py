"""The wearer's body (``hand_anchor=body``): a torso that turns slowly after the head, and
where every hand is anchored, so that a head turn moves the hands in the image as it moves
the world.

- **Torso.** The head's rotation in space is the head-motion process's (``motion``): in
  large gaze shifts it is much the same whether or not the trunk turns, the neck taking up
  the difference (Land 2004, "The coordination of rotations of the eyes, head and trunk in
  saccadic turns produced in natural situations"). The trunk turns about the vertical
  through the neck, after the head and more slowly: in large voluntary reorientations the
  eyes, head and trunk start about 0.5, 0.6 and 0.7 s after the target appears
  (Anastasopoulos et al. 2009, "Gaze, head and trunk coordination"). Small and medium turns
  are head on trunk. So the torso's yaw is ``fraction`` of the head's yaw beyond a
  ``dead_zone_deg``, delayed by ``lag_s`` and smoothed by two first-order lags of
  ``timescale_s`` each; the four are drawn per sequence (``TORSO_*``). The torso sways with
  the body (``HeadMotion.sway_m``), not with the head's lean to the table.
- **The wearer's hands** are anchored to the torso: a hand track's pose (``hands``: x, y,
  angle, scale, with its moves, holds and reaches) places a fronto-parallel plane in the
  torso's *reference view* (the view of a head turned ``WEARER_VIEW_PITCH_DEG`` down to the
  table, on the torso) at the depth where a hand and forearm of ``WEARER_HAND_M`` look that
  big. When the head looks where the reference view does, the hand is where today's
  screen-space hand would be; when it turns, the hand stays with the body.
- **The partner's hands** are anchored in the world, the same way, in a world-fixed
  reference view across the table (``PARTNER_VIEW_PITCH_DEG``), drawn at
  ``PARTNER_SCALE`` of their track's size (an adult hand at about 1 m). The toys lie on the
  table (``scene``), so they are in the world already.
- **Held up to the face.** An object held up in front of the face (a toy looked at closely,
  a phone) moves with the head while it is held there: a wearer's visit that carries a toy
  lifts it with probability ``HELD_UP_PROB``, once, for ``HELD_UP_S`` seconds, easing into
  and out of the head's frame over ``HELD_UP_EASE_S`` (minimum jerk). While held, the
  hand's reference view is the camera's own, so it sits still in the image (its own moves
  aside) whatever the head does. ``held_up_share`` reports the share of frames.

Every hand stays a textured plane whose image is a homography per frame, so flow and truth
stay exact (``groundtruth``).

Convention: world axes as ``scene`` (x right, y down, z forward, metres, origin at the
wearer's neutral eye position); a reference view has camera axes (x right, y down, z along
its line of sight); ``R`` maps view (or torso) coordinates to world coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hmbench import geometry
from hmbench_datasets.synthetic import hands
from hmbench_datasets.synthetic.motion import HeadMotion, euler_to_matrices, minimum_jerk

# The torso's drawn parameters (uniform ranges).
TORSO_LAG_S = (0.05, 0.2)         # trunk onset after the head's (0.1 s in Anastasopoulos et al.)
TORSO_FRACTION = (0.25, 0.6)      # share of the head's yaw beyond the dead zone that the trunk takes
TORSO_DEAD_ZONE_DEG = (15.0, 35.0)  # smaller turns are head on trunk
TORSO_TIMESCALE_S = (0.2, 0.45)   # each of the trunk's two first-order lags
NECK_M = np.array([0.0, 0.0, -0.09])  # the trunk's vertical axis passes through the neck, behind the eyes
# Reference views of the hand tracks.
WEARER_VIEW_PITCH_DEG = -35.0     # a head turned down to the table
PARTNER_VIEW_PITCH_DEG = -20.0    # the far half of the table, from the wearer's eyes
WEARER_HAND_M = 0.35              # a child's hand and forearm as the sprite shows them
PARTNER_HAND_M = 0.42
PARTNER_SCALE = 0.45              # partner's hands at ~1 m: this share of their track's size
EXIT_MARGIN = 0.7                 # visits start and end this far (image heights) beyond the view
# Held up to the face.
HELD_UP_PROB = 0.3                # of the wearer's visits that carry a toy
HELD_UP_S = (0.5, 2.0)
HELD_UP_EASE_S = 0.25
_PARTNER_VARIANTS = np.array([owner == "partner" for owner, _, _ in hands.VARIANTS])
_HOLDS_TOY = np.array([owner == "wearer" and toy for owner, _, toy in hands.VARIANTS])


@dataclass(frozen=True)
class Torso:
    """The wearer's torso at every frame.

    Attributes:
        yaw_deg: (N,) float64 yaw about the vertical through the neck (positive: right, as the head's).
        sway_m: (N, 3) float64 the body's sway (world metres).
        lag_s, fraction, dead_zone_deg, timescale_s: this sequence's drawn parameters.
    """

    yaw_deg: np.ndarray
    sway_m: np.ndarray
    lag_s: float
    fraction: float
    dead_zone_deg: float
    timescale_s: float

    def rotations(self) -> np.ndarray:
        """(N, 3, 3) torso -> world rotations."""
        zeros = np.zeros_like(self.yaw_deg)
        return euler_to_matrices(np.stack([self.yaw_deg, zeros, zeros], axis=1))

    def eye_positions_m(self) -> np.ndarray:
        """(N, 3) where the torso carries the neutral eye position (its reference views' centre)."""
        return NECK_M - self.rotations() @ NECK_M + self.sway_m


@dataclass(frozen=True)
class HandAnchors:
    """Each hand slot's reference view in the world at every frame (``hand_anchors``).

    Attributes:
        rotation: (N, S, 3, 3) float64 view -> world.
        centre_m: (N, S, 3) float64 the view's centre, world metres.
        held_up: (N, S) float64 in [0, 1], how far the hand has moved into the head's frame.
    """

    rotation: np.ndarray
    centre_m: np.ndarray
    held_up: np.ndarray


def head_yaw_deg(orientations: np.ndarray) -> np.ndarray:
    """(N,) yaw (degrees) of (N, 3, 3) camera-to-world rotations ``Ry(yaw) Rx(pitch) Rz(roll)``."""
    return np.degrees(np.arctan2(orientations[:, 0, 2], orientations[:, 2, 2]))


def simulate_torso(motion: HeadMotion, rng: np.random.Generator) -> Torso:
    """The torso of one sequence, following its head (``rng``: the sequence's body stream)."""
    lag_s = float(rng.uniform(*TORSO_LAG_S))
    fraction = float(rng.uniform(*TORSO_FRACTION))
    dead_zone = float(rng.uniform(*TORSO_DEAD_ZONE_DEG))
    timescale = float(rng.uniform(*TORSO_TIMESCALE_S))
    yaw = head_yaw_deg(motion.orientations)
    target = fraction * np.sign(yaw) * np.maximum(np.abs(yaw) - dead_zone, 0.0)
    lag = int(round(lag_s * motion.fps))
    delayed = np.concatenate([np.full(min(lag, len(target)), target[0] if len(target) else 0.0), target])[:len(target)]
    # Two causal first-order lags: a smooth, slow start, and each frame depends only on earlier ones.
    a = 1.0 - np.exp(-1.0 / (timescale * motion.fps))
    out = delayed.copy()
    for _ in range(2):
        state = out[0] if len(out) else 0.0
        for i in range(len(out)):
            state += a * (out[i] - state)
            out[i] = state
    sway = motion.sway_m if motion.sway_m is not None else np.zeros((motion.n_frames, 3))
    return Torso(yaw_deg=out, sway_m=sway, lag_s=lag_s, fraction=fraction, dead_zone_deg=dead_zone,
                 timescale_s=timescale)


def held_up_spells(tracks: hands.HandTracks, fps: float, rng: np.random.Generator) -> np.ndarray:
    """(N, S) float64 in [0, 1]: how far each slot's hand is held up to the face (1: in the head's frame).

    One spell at most per visit (a run of visible frames) whose first frame shows the
    wearer's hand with a toy, with probability ``HELD_UP_PROB``; it starts anywhere in the
    visit and lasts ``HELD_UP_S`` (clipped to the visit), easing in and out.
    """
    n, slots = tracks.visible.shape
    share = np.zeros((n, slots))
    ease = max(1.0, HELD_UP_EASE_S * fps)
    for slot in range(slots):
        shown = np.concatenate([[False], tracks.visible[:, slot], [False]])
        edges = np.flatnonzero(shown[1:] != shown[:-1])
        for i0, i1 in zip(edges[0::2], edges[1::2]):
            lifted = rng.random() < HELD_UP_PROB
            start_frac, length_s = rng.random(), rng.uniform(*HELD_UP_S)
            if not (lifted and _HOLDS_TOY[tracks.variant[i0, slot]]):
                continue
            length = min(i1 - i0, int(round(length_s * fps)))
            s0 = i0 + int(start_frac * (i1 - i0 - length))
            t = np.arange(i0, i1, dtype=np.float64)
            rise = minimum_jerk((t - s0) / ease)
            fall = minimum_jerk((s0 + length - t) / ease)
            share[i0:i1, slot] = np.minimum(rise, fall)
    return share


def hand_anchors(motion: HeadMotion, torso: Torso, tracks: hands.HandTracks, held_up: np.ndarray) -> HandAnchors:
    """Every slot's reference view at every frame: the torso's for the wearer's hands, the
    world's for the partner's, eased into the camera's own while ``held_up`` (N, S)."""
    n, slots = tracks.visible.shape
    wearer_view = torso.rotations() @ euler_to_matrices(np.array([[0.0, WEARER_VIEW_PITCH_DEG, 0.0]]))
    partner_view = euler_to_matrices(np.array([[0.0, PARTNER_VIEW_PITCH_DEG, 0.0]]))[0]
    partner = _PARTNER_VARIANTS[tracks.variant]                        # (N, S)
    rotation = np.where(partner[..., None, None], partner_view, wearer_view[:, None])
    centre = np.where(partner[..., None], 0.0, torso.eye_positions_m()[:, None])
    for f, s in zip(*np.nonzero(held_up > 0.0)):
        w = held_up[f, s]
        # Towards the camera's own pose: the rotation along the geodesic, the centre on the line.
        step = geometry.matrix_to_rotvec(rotation[f, s].T @ motion.orientations[f])
        rotation[f, s] = rotation[f, s] @ geometry.rotvec_to_matrix(w * step)
        centre[f, s] = (1.0 - w) * centre[f, s] + w * motion.positions_m[f]
    return HandAnchors(rotation=rotation, centre_m=centre, held_up=held_up)


def hand_homographies(sprites: list[hands.Sprite], variant: np.ndarray, pose: np.ndarray, view_rotation: np.ndarray,
                      view_centre_m: np.ndarray, K: np.ndarray, R_camera: np.ndarray, c_camera_m: np.ndarray,
                      width: int, height: int) -> np.ndarray:
    """(M, 3, 3) sprite texel -> image pixel (third component: depth) of M hands as world planes.

    Args:
        sprites: the sequence's sprites; variant: (M,) int index into them.
        pose: (M, 4) track poses (``HandTracks.pose``), in each hand's reference view.
        view_rotation: (M, 3, 3) view -> world; view_centre_m: (M, 3) (``HandAnchors``).
        K: (3, 3) intrinsics at ``width x height`` (the reference views use them too).
        R_camera: (M, 3, 3) camera-to-world; c_camera_m: (M, 3) camera centres.
    """
    pose = np.array(pose, dtype=np.float64)
    partner = _PARTNER_VARIANTS[variant]
    pose[partner, 3] *= PARTNER_SCALE
    length_m = np.where(partner, PARTNER_HAND_M, WEARER_HAND_M)
    depth_m = length_m * K[1, 1] / (pose[:, 3] * height)              # the plane's distance in its view
    S = hands.sprite_homographies(sprites, variant, pose, width, height)  # texel -> reference-view pixel
    in_view = depth_m[:, None, None] * (np.linalg.inv(K) @ S)          # texel -> view metres (z = depth)
    world = view_rotation @ in_view
    world[:, :, 2] += view_centre_m - c_camera_m
    return K @ R_camera.transpose(0, 2, 1) @ world


def held_up_share(held_up: np.ndarray, visible: np.ndarray) -> float:
    """Share of frames in which some hand is at least half held up to the face."""
    return float(((held_up >= 0.5) & visible).any(axis=1).mean()) if visible.size else 0.0
