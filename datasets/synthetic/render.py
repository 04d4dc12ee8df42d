"""Rasterise textured planar layers into a frame, anti-aliased, with a label image.

Every layer (a room wall, the table, the partner, a hand) is a texture and a homography
from its texels to image pixels, so drawing it is one ``cv2.warpPerspective`` into the
bounding box of its visible polygon. Layers are drawn in painter's order (later ones
cover earlier ones). A label image records which layer each pixel shows; the exact flow
follows from it (``groundtruth``).

Anti-aliasing without drawing every pixel several times: textures are drawn at
``prefilter_factor`` times the detail a frame resolves and area-averaged once, when the
stack is built, so a pixel's colour is the mean of the fine texels it covers, as in a
supersampled render; layers with an alpha (the partner, the hands, the table) are blended
over what lies behind them by their coverage of each pixel, the bilinear sample of their
area-averaged alpha. Only the creases between the room's faces stay hard-edged.

Convention: homographies map texel ``(s, t, 1)`` (pixel-centre coordinates of the texture
as drawn) to image pixels at the output resolution (pixel centres at integers, as in
``hmbench.Camera``); for perspective layers the third component is the point's depth.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

_MIN_DEPTH = 0.01  # clip surfaces closer than this (metres, for perspective layers)
_MARGIN_TEXELS = 8
NO_LABEL = 255
# Hot OpenCV calls take these positionally (keyword arguments cost them about half a microsecond each).
_LINEAR, _CONSTANT, _BY_255 = cv2.INTER_LINEAR, cv2.BORDER_CONSTANT, 1 / 255


@dataclass(frozen=True)
class Layer:
    """Something to draw.

    Attributes:
        texture: (h, w, 3) uint8 RGB.
        alpha: (h, w) uint8 coverage, or None for an opaque rectangle.
        perspective: True for world planes (clipped at the camera), False for screen-space sprites.

    A layer with an alpha is blended over what lies behind it by its coverage of each
    pixel; one without is drawn with hard edges (the room's faces, which tile the view).
    """

    texture: np.ndarray
    alpha: np.ndarray | None
    perspective: bool = True


def supersample_matrix(factor: int) -> np.ndarray:
    """(3, 3) coarse pixel -> pixel of a ``factor`` times finer grid (``u' = f u + (f - 1) / 2``)."""
    off = (factor - 1) / 2.0
    return np.array([[factor, 0.0, off], [0.0, factor, off], [0.0, 0.0, 1.0]])


def prefilter(image: np.ndarray, factor: int, border: int) -> np.ndarray:
    """Area-average ``image`` ((h, w) or (h, w, C) uint8) by ``factor``.

    The far edges are first padded to a multiple of ``factor`` (``border``, a cv2 border
    type), so a coarse texel ``s`` covers fine texels ``f s`` to ``f s + f - 1`` exactly.
    """
    if factor == 1:
        return image
    h, w = image.shape[:2]
    bottom, right = -h % factor, -w % factor
    padded = cv2.copyMakeBorder(image, 0, bottom, 0, right, border, value=0)
    size = (padded.shape[1] // factor, padded.shape[0] // factor)
    return cv2.resize(padded, size, interpolation=cv2.INTER_AREA)


class LayerStack:
    """Layers in painter's order, ready to be drawn many times.

    Args:
        layers: what to draw; a later layer covers an earlier one. Homographies passed to
            ``render`` refer to these textures' texels.
        prefilter_factor: the textures hold this many texels per texel a frame resolves
            (per axis); they are area-averaged by it once, here.
    """

    def __init__(self, layers: Sequence[Layer], prefilter_factor: int = 1) -> None:
        self.layers = list(layers)
        f, m = int(prefilter_factor), _MARGIN_TEXELS
        corners = []
        # Per layer, what is warped: (h, w, 4) uint8, area-averaged and padded. Opaque layers
        # are RGB with a fourth channel that is never read (OpenCV warps four channels about
        # 20% faster than three, to the same values per channel); cut-outs are RGBA with
        # colour premultiplied by alpha.
        self._textures = []
        for layer in self.layers:
            th, tw = layer.texture.shape[:2]
            # The drawn polygon is the hull of the texel centres. Rasterisation may take in
            # pixels up to about a pixel outside it; a replicated margin gives them the
            # edge's colour instead of the border's black.
            corners.append([[0.0, tw - 1.0, tw - 1.0, 0.0], [0.0, 0.0, th - 1.0, th - 1.0], [1.0, 1.0, 1.0, 1.0]])
            if layer.alpha is None:
                tex = prefilter(layer.texture, f, cv2.BORDER_REPLICATE)
                tex = cv2.copyMakeBorder(tex, m, m, m, m, cv2.BORDER_REPLICATE)
                self._textures.append(cv2.cvtColor(tex, cv2.COLOR_RGB2RGBA))
            else:
                # Premultiplied, so averaging (here and in the bilinear warp) mixes colour by coverage.
                alpha = layer.alpha[..., None].astype(np.uint16)
                rgb = ((layer.texture * alpha + 127) // 255).astype(np.uint8)
                rgba = prefilter(np.dstack([rgb, layer.alpha]), f, cv2.BORDER_CONSTANT)
                self._textures.append(cv2.copyMakeBorder(rgba, m, m, m, m, cv2.BORDER_CONSTANT, value=0))
        self._corners = np.array(corners, dtype=np.float64).reshape(len(self.layers), 3, 4)
        self._perspective = np.array([layer.perspective for layer in self.layers], dtype=bool)
        self._blended = [layer.alpha is not None for layer in self.layers]
        self._fill = np.zeros((len(self.layers), 0, 0), np.uint8)  # see _label_fill
        # Warped texel (area-averaged, padded) -> texel of the layer's texture.
        unpad = np.array([[1.0, 0.0, -m], [0.0, 1.0, -m], [0.0, 0.0, 1.0]])
        self._from_warped = supersample_matrix(f) @ unpad

    def __len__(self) -> int:
        return len(self.layers)

    def render(self, homographies: np.ndarray, width: int, height: int,
               with_labels: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """Draw the layers at ``width x height``.

        Args:
            homographies: (L, 3, 3) float64 texel -> output pixel per layer; rows of NaN
                skip a layer.
            width, height: output size in pixels.
            with_labels: also return which layer each pixel shows (at a blended edge: the
                layer that covers at least half of the pixel).

        Returns:
            (H, W, 3) uint8 RGB, and (H, W) uint8 layer indices (``NO_LABEL`` where nothing
            was drawn) or None.
        """
        image, labels = self.render_batch([homographies], width, height, with_labels)[0]
        assert image is not None  # render_batch draws the image unless told not to
        return image, labels

    def render_batch(self, homographies: Sequence[np.ndarray], width: int, height: int, with_labels: bool = False,
                     with_image: bool = True) -> list[tuple[np.ndarray | None, np.ndarray | None]]:
        """``render`` for several frames ((L, 3, 3) homographies each), culled and projected at once.

        ``with_image=False`` draws only the labels (image None): the same labels, for less work.
        """
        W, H = width, height
        Hb = np.stack(homographies)                              # (B, L, 3, 3)
        P = Hb @ self._corners                                   # (B, L, 3, 4) projected corners
        # The view's planes as half-spaces of homogeneous pixels (x, y, depth), inside >= 0:
        # near, left, right, top, bottom. Homogeneous, so valid for points at any depth.
        view = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.5], [-1.0, 0.0, W - 0.5], [0.0, 1.0, 0.5], [0.0, -1.0, H - 0.5]])
        F = view @ P                                             # (B, L, 5, 4)
        F[:, :, 0] -= _MIN_DEPTH
        in_front = ((F[:, :, 0] >= 0.0).all(axis=2) | ~self._perspective).tolist()
        # Frustum culling: a layer whose corners all lie beyond one of the planes is unseen.
        seen = np.isfinite(Hb[:, :, :, 2]).all(axis=2) & ~(F < 0.0).all(axis=3).any(axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = (P[:, :, :2, :] / P[:, :, 2:3, :]).transpose(0, 1, 3, 2).astype(np.float32)
        G = Hb @ self._from_warped                               # warped texel -> pixel
        frame_rect = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, H - 0.5], [-0.5, H - 0.5]], np.float32)
        shown = [np.flatnonzero(row).tolist() for row in seen]
        out = []
        for b, front in enumerate(in_front):
            # Drawn in four channels (the fourth is scratch), returned as RGB.
            canvas = np.zeros((H, W, 4), np.uint8) if with_image else None
            labels = np.full((H, W), NO_LABEL, np.uint8) if with_labels else None
            Pb, xyb, Gb = P[b], xy[b], G[b]
            for k in shown[b]:
                in_view = front[k]
                poly = xyb[k] if in_view else _clip_in_front(Pb[k].T.tolist())
                self._draw(k, poly, in_view, Gb[k].tolist(), frame_rect, W, H, canvas, labels)
            out.append((None if canvas is None else cv2.cvtColor(canvas, cv2.COLOR_RGBA2RGB), labels))
        return out

    def _draw(self, k: int, poly: np.ndarray, in_front: bool, G: list[list[float]], frame_rect: np.ndarray,
              W: int, H: int, image: np.ndarray | None, labels: np.ndarray | None) -> None:
        """Draw layer ``k`` (image polygon (K, 2) float32, warped texel -> pixel ``G``) into the frame.

        ``frame_rect`` is the frame's outline, (4, 2) float32 pixels, ``W`` x ``H`` its size;
        ``image`` ((H, W, 4) uint8, RGB and scratch) or ``labels`` may be None (not drawn).
        """
        area, visible = cv2.intersectConvexConvex(poly, frame_rect)
        if visible is None or area <= 0.0:
            return
        blended = self._blended[k]
        # Every pixel whose centre may lie in the polygon (and, for blended edges, the
        # pixels its coverage ramp reaches).
        bx, by, bw, bh = cv2.boundingRect(visible)
        grow = 1 if blended else 0
        x0, y0 = max(0, bx - grow), max(0, by - grow)
        x1, y1 = min(W, bx + bw + grow), min(H, by + bh + grow)
        if x1 <= x0 or y1 <= y0:
            return
        (a, b, c), (d, e, f), (g0, g1, g2) = G                   # shifted to the box's corner
        M = np.array([a - x0 * g0, b - x0 * g1, c - x0 * g2, d - y0 * g0, e - y0 * g1, f - y0 * g2,
                      g0, g1, g2]).reshape(3, 3)
        size = (x1 - x0, y1 - y0)
        dst = None if image is None else image[y0:y1, x0:x1]
        lab = None if labels is None else labels[y0:y1, x0:x1]
        if not blended and (area >= W * H - 1e-3 or _covers(visible, area, x0, y0, x1, y1)):
            if dst is not None:
                cv2.warpPerspective(self._textures[k], M, size, dst, _LINEAR, _CONSTANT)
            if lab is not None:
                lab[:] = k
            return
        warped = None
        if dst is not None or blended:  # a blended layer's labels need its coverage
            warped = cv2.warpPerspective(self._textures[k], M, size, None, _LINEAR, _CONSTANT)
        polygon = None
        if not blended or not in_front:
            polygon = np.zeros((size[1], size[0]), np.uint8)
            cv2.fillPoly(polygon, [(visible * 16.0 + 0.5).astype(np.int32)], 255, cv2.LINE_8, 4,
                         (-16 * x0, -16 * y0))
        if not blended:  # a room face: the faces tile the view, so hard edges leave no gaps
            assert polygon is not None  # drawn for every unblended layer
            if dst is not None:
                assert warped is not None  # warped whenever there is an image
                cv2.copyTo(warped, polygon, dst)
            if lab is not None:
                cv2.copyTo(self._label_fill(k, size), polygon, lab)
            return
        assert warped is not None  # warped for every blended layer
        cover = cv2.extractChannel(warped, 3)
        if polygon is not None:                                    # clipped at the camera
            cover = cv2.multiply(cover, polygon, None, _BY_255)
        if dst is not None:
            colour = warped                                        # premultiplied by cover
            if polygon is not None:
                colour = cv2.multiply(colour, cv2.cvtColor(polygon, cv2.COLOR_GRAY2RGBA), None, _BY_255)
            _over(dst, colour, cover)
        if lab is not None:
            cv2.copyTo(self._label_fill(k, size), cv2.threshold(cover, 127, 255, cv2.THRESH_BINARY)[1], lab)

    def _label_fill(self, k: int, size: tuple[int, int]) -> np.ndarray:
        """(h, w) uint8 filled with ``k``, a view of a cached array (to copy under a mask)."""
        w, h = size
        if self._fill.shape[1] < h or self._fill.shape[2] < w:
            self._fill = np.broadcast_to(np.arange(len(self.layers), dtype=np.uint8)[:, None, None],
                                         (len(self.layers), max(h, self._fill.shape[1]), max(w, self._fill.shape[2])))
            self._fill = np.ascontiguousarray(self._fill)
        return self._fill[k, :h, :w]


def _over(dst: np.ndarray, colour: np.ndarray, cover: np.ndarray) -> None:
    """``dst = colour + dst * (1 - cover)`` in place: (h, w, 4) uint8, premultiplied colour, (h, w) uint8 cover.

    The fourth channel is scratch (it is scaled by 255 / 255 and gets colour's fourth channel).
    """
    cv2.multiply(dst, cv2.cvtColor(cv2.bitwise_not(cover), cv2.COLOR_GRAY2RGBA), dst, _BY_255)
    cv2.add(dst, colour, dst)


def _clip_in_front(corners: list[list[float]]) -> np.ndarray:
    """(K, 2) float32 image polygon of four projected corners ((x, y, depth) each), clipped to
    depth >= ``_MIN_DEPTH``."""
    out = []
    for i in range(4):
        ax, ay, aw = corners[i]
        bx, by, bw = corners[(i + 1) % 4]
        if aw >= _MIN_DEPTH:
            out.append((ax / aw, ay / aw))
        if (aw >= _MIN_DEPTH) != (bw >= _MIN_DEPTH):
            t = (_MIN_DEPTH - aw) / (bw - aw)
            out.append(((ax + t * (bx - ax)) / _MIN_DEPTH, (ay + t * (by - ay)) / _MIN_DEPTH))
    return np.array(out, np.float32)


def _covers(poly: np.ndarray, area: float, x0: int, y0: int, x1: int, y1: int) -> bool:
    """True when the convex polygon (K, 2) of ``area`` contains every pixel centre of the box [x0, x1) x [y0, y1).

    A polygon that holds the box's corner pixel centres holds the rectangle between them,
    so one smaller than that (by a margin far above rounding) cannot: most are, and skip the tests.
    """
    if area < (x1 - 1 - x0) * (y1 - 1 - y0) - 1.0:
        return False
    contour = poly.reshape(-1, 1, 2)
    for x, y in ((x0, y0), (x1 - 1, y0), (x1 - 1, y1 - 1), (x0, y1 - 1)):
        if cv2.pointPolygonTest(contour, (float(x), float(y)), False) < 0:
            return False
    return True
