"""The synthetic lab's geometry: a draped room, a table with toys, a partner across it.

Every surface is a textured rectangle (a ``Plane``), so its image under any camera pose is
a homography and its optical flow between two poses is exact. The room is a box around the
wearer (each pixel's ray leaves it through exactly one wall), the table top lies below the
eyes, and the partner is a cut-out figure standing behind the far edge of the table who
sways and turns on their own.

Convention: world axes x right, y down, z forward (towards the partner), metres, origin
at the wearer's neutral eye position (see ``motion``). A texel ``(s, t)`` of a plane
(pixel-centre coordinates of its texture) lies at ``origin + s * axis_u + t * axis_v``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hmbench_datasets.synthetic import textures, variation
from hmbench_datasets.synthetic.motion import smooth_noise
from hmbench_datasets.synthetic.variation import Look

ROOM_M = {"x": (-2.6, 2.6), "y": (-1.75, 1.0), "z": (-2.0, 3.4)}  # y: ceiling (up) to floor (down)
TABLE_Y_M = 0.42                     # table top, below the eyes
TABLE_X_M, TABLE_Z_M = (-0.65, 0.65), (0.12, 1.05)
PARTNER_Z_M = 1.38
PARTNER_SIZE_M = (0.9, 1.5)          # width, height of the cut-out
PARTNER_TOP_Y_M = -0.52
PARTNER_PIVOT_M = np.array([0.0, TABLE_Y_M, PARTNER_Z_M])
_MAX_TEXTURE_PX = 2048


@dataclass(frozen=True)
class Plane:
    """A textured rectangle in the world.

    Attributes:
        name: ``wall-front``, ``floor``, ``table``, ``partner``, ...
        texture: (h, w, 3) uint8 RGB.
        alpha: (h, w) uint8 coverage (cut-outs), or None for an opaque rectangle.
        origin_m: (3,) world position of texel (0, 0).
        axis_u_m, axis_v_m: (3,) world step per texel along the texture's x and y.
        moves: True for the partner, whose pose changes over time.
    """

    name: str
    texture: np.ndarray
    alpha: np.ndarray | None
    origin_m: np.ndarray
    axis_u_m: np.ndarray
    axis_v_m: np.ndarray
    moves: bool = False

    def homography(self, K: np.ndarray, R: np.ndarray, c_m: np.ndarray,
                   pose: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """(3, 3) texel ``(s, t, 1)`` -> image pixel (homogeneous; third component = depth).

        Args:
            K: (3, 3) intrinsics. R: (3, 3) camera-to-world. c_m: (3,) camera centre.
            pose: the plane's own rigid motion about ``PARTNER_PIVOT_M``: ((3, 3) rotation,
                (3,) translation in metres), or None when it stands still.
        """
        o, a_u, a_v = self.origin_m, self.axis_u_m, self.axis_v_m
        if pose is not None:
            Rp, tp = pose
            o = PARTNER_PIVOT_M + Rp @ (o - PARTNER_PIVOT_M) + tp
            a_u, a_v = Rp @ a_u, Rp @ a_v
        return K @ R.T @ np.stack([a_u, a_v, o - c_m], axis=1)


def texel_size_m(distance_m: float, focal_px: float) -> float:
    """Texel size that matches one rendered pixel at ``distance_m`` for focal length ``focal_px``."""
    return distance_m / focal_px


def build_planes(preset: str, rng_for: Callable[[str], np.random.Generator], focal_px: float, toy_count: int,
                 with_partner: bool, look: Look | None = None) -> list[Plane]:
    """The scene's planes in painter's order: six room faces, then the partner, then the table.

    Args:
        preset: ``lab``, ``textured`` or ``blank`` (ignored when ``look`` is given).
        rng_for: the sequence's random stream for one part of the scene, by name (each plane
            and the toys have their own, so the toy layout and the clothes do not depend
            on the texture resolution).
        focal_px: focal length of the rendering camera in pixels (sets texture detail).
        toy_count: toys on the table.
        with_partner: include the partner.
        look: a ``varied`` sequence's surface styles, tint and photo posters
            (``variation.Look``); None: every surface in the preset's style.
    """
    (x0, x1), (y0, y1), (z0, z1) = ROOM_M["x"], ROOM_M["y"], ROOM_M["z"]
    ex, ey, ez = np.eye(3)
    # name, corner (texel 0, 0), u direction, v direction, u length, v length, typical distance
    faces = [
        ("wall-front", np.array([x0, y0, z1]), ex, ey, x1 - x0, y1 - y0, z1),
        ("wall-back", np.array([x1, y0, z0]), -ex, ey, x1 - x0, y1 - y0, -z0),
        ("wall-left", np.array([x0, y0, z0]), ez, ey, z1 - z0, y1 - y0, -x0),
        ("wall-right", np.array([x1, y0, z1]), -ez, ey, z1 - z0, y1 - y0, x1),
        ("floor", np.array([x0, y1, z1]), ex, -ez, x1 - x0, z1 - z0, y1),
        ("ceiling", np.array([x0, y0, z0]), ex, ez, x1 - x0, z1 - z0, -y0),
    ]
    planes = []
    for name, corner, u, v, len_u, len_v, distance in faces:
        texel = max(texel_size_m(distance, focal_px), max(len_u, len_v) / _MAX_TEXTURE_PX)
        # Texel centres run from half a texel before the face's corner to at least half a
        # texel past its far edges: neighbouring faces overlap a little, leaving no gaps.
        w, h = int(np.ceil(len_u / texel)) + 2, int(np.ceil(len_v / texel)) + 2
        if look is None:
            tex = _room_texture(preset, name, rng_for(name), h, w, texel)
        else:
            tex = _varied_texture(look, name, rng_for(name), h, w, texel)
            if name in look.photo_surfaces:
                variation.paste_photos(rng_for(name + ":photos"), tex, texel, look.photos, (0.3, 1.4), (1, 4))
        planes.append(Plane(name, tex, None, corner - 0.5 * texel * (u + v), u * texel, v * texel))
    if with_partner:
        texel = texel_size_m(PARTNER_Z_M, focal_px)
        w, h = int(np.ceil(PARTNER_SIZE_M[0] / texel)), int(np.ceil(PARTNER_SIZE_M[1] / texel))
        tex, alpha = textures.partner(rng_for("partner"), h, w, texel)
        origin = np.array([-PARTNER_SIZE_M[0] / 2, PARTNER_TOP_Y_M, PARTNER_Z_M])
        planes.append(Plane("partner", tex, alpha, origin, ex * texel, ey * texel, moves=True))
    texel = texel_size_m(0.55, focal_px)
    len_u, len_v = TABLE_X_M[1] - TABLE_X_M[0], TABLE_Z_M[1] - TABLE_Z_M[0]
    w, h = int(np.ceil(len_u / texel)) + 1, int(np.ceil(len_v / texel)) + 1
    if look is None:
        tex = _table_texture(preset, rng_for("table"), h, w, texel)
    else:
        tex = _varied_texture(look, "table", rng_for("table"), h, w, texel)
        if "table" in look.photo_surfaces:
            variation.paste_photos(rng_for("table:photos"), tex, texel, look.photos, (0.12, 0.6), (1, 3))
    textures.draw_toys(rng_for("toys"), tex, texel, toy_count)
    # Texture rows run from the far edge (top of the texture) to the near edge; texel
    # centres span the table top (the polygon drawn is the texel centres' hull).
    origin = np.array([TABLE_X_M[0], TABLE_Y_M, TABLE_Z_M[1]])
    planes.append(Plane("table", tex, None, origin, ex * texel, -ez * texel))
    return planes


def partner_poses(n_frames: int, fps: float, rng: np.random.Generator) -> np.ndarray:
    """(N, 5) float64 partner motion per frame: yaw_deg, lean_deg, dx_m, dy_m, dz_m.

    Turned into rigid motions by ``partner_rigid_motions``.

    The partner sways, turns and leans towards the table on their own, independently of
    the wearer's head.
    """
    slow = smooth_noise(rng, n_frames, 5, 1.2 * fps)
    scale = np.array([7.0, 4.0, 0.04, 0.01, 0.03])
    return slow * scale


def partner_rigid_motions(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((N, 3, 3) rotations, (N, 3) translations) about ``PARTNER_PIVOT_M`` for ``partner_poses`` rows."""
    yaw, lean = np.radians(poses[:, 0]), np.radians(poses[:, 1])
    cy, sy, cl, sl = np.cos(yaw), np.sin(yaw), np.cos(lean), np.sin(lean)
    n = len(poses)
    Ry = np.zeros((n, 3, 3))
    Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 1, 1], Ry[:, 2, 0], Ry[:, 2, 2] = cy, sy, 1.0, -sy, cy
    # Positive lean tips the top of the figure towards the wearer (-z).
    Rx = np.zeros((n, 3, 3))
    Rx[:, 0, 0], Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = 1.0, cl, sl, -sl, cl
    return Ry @ Rx, np.ascontiguousarray(poses[:, 2:5], dtype=np.float64)


def _room_texture(preset: str, name: str, rng: np.random.Generator, h: int, w: int, texel: float) -> np.ndarray:
    if preset == "textured":
        return textures.rich(rng, h, w, texel)
    if preset == "blank":
        return textures.plain(rng, h, w, texel, (238.0, 238.0, 235.0), grain=0.004, mottle=0.01)
    if name == "floor":
        return textures.carpet(rng, h, w, texel)
    if name == "ceiling":
        return textures.ceiling(rng, h, w, texel)
    return textures.drapes(rng, h, w, texel)


def _varied_texture(look: Look, name: str, rng: np.random.Generator, h: int, w: int, texel: float) -> np.ndarray:
    style = look.styles[name]
    if style == "tinted":
        if name == "table":
            return textures.plain(rng, h, w, texel, look.tint_rgb, grain=0.02, mottle=0.04)
        return textures.drapes(rng, h, w, texel, look.fold_contrast, look.tint_rgb)
    if style == "textured":
        return textures.rich(rng, h, w, texel, look.shape_density)
    if name == "table":
        return _table_texture(style, rng, h, w, texel)
    return _room_texture(style, name, rng, h, w, texel)


def _table_texture(preset: str, rng: np.random.Generator, h: int, w: int, texel: float) -> np.ndarray:
    if preset == "textured":
        return textures.rich(rng, h, w, texel)
    if preset == "blank":
        return textures.plain(rng, h, w, texel, (236.0, 236.0, 233.0), grain=0.004, mottle=0.01)
    return textures.plain(rng, h, w, texel, (232.0, 230.0, 224.0), grain=0.015, mottle=0.03)
