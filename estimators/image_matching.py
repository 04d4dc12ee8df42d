"""Image matching for kornia-rotation's large-motion retry: coarse correspondences of any
length between two grey frames, warps by a homography, and how well a warp aligns them.

- ``template_matches`` (``template_matches_batch`` for many pairs at once) and
  ``orb_matches``: sparse matches with no limit on their length
  (DIS loses motion beyond ~25 px); ``shift_clusters_px``: the global shifts they vote
  for; ``templates_agree``: whether matches contradict a motion. ``orb_tools``: the
  per-thread ORB detector and matcher, shared with the homography baseline.
- ``warp_points_px`` and ``prealigned_flow``: a homography applied to pixels, and DIS
  flow computed after pre-aligning the second frame by one.
- ``texture_weight`` and ``photometric_agreement`` (``photometric_agreements`` for several
  warps of one pair): where a frame is matchable, and the share of it a warp aligns.

Frames are (H, W) uint8 grey (``hmbench.flow.grey``); homographies (3, 3) map first-frame
pixels to second-frame pixels.
"""

from __future__ import annotations

import threading
from typing import Any

import cv2
import numpy as np
import torch
from numpy.lib.stride_tricks import sliding_window_view

from hmbench import flow as hflow

#: Grey-level standard deviation below which a template patch is flat: it would match anywhere.
MIN_PATCH_STD = 2.0
#: ORB matches kept per pair, the best first (``orb_matches``).
ORB_MAX_MATCHES = 128
#: Fewer matched templates than this cannot contradict a motion (``templates_agree``).
MIN_AGREEING_TEMPLATES = 3
#: ``photometric_agreement`` scores 0 when less than this share of the first frame's
#: texture stays in view: a warp that moves the frame out of view aligns nothing.
MIN_OVERLAP_SHARE = 0.1


def template_matches(a: np.ndarray, b: np.ndarray, *, frame_px: int, patch_px: int, grid: int,
                     min_ncc: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coarse correspondences with no limit on their length, for pre-alignment.

    Both frames are reduced to ``frame_px`` x ``frame_px``, and a ``grid`` x ``grid``
    lattice of ``patch_px``-pixel patches of ``a`` (pixels of the reduced frame) is matched
    over all of ``b`` (normalised cross-correlation, OpenCV's ``TM_CCOEFF_NORMED``; a
    flat window of ``b`` scores 0); a match counts when textured (grey levels with a
    standard deviation of at least ``MIN_PATCH_STD``) and above ``min_ncc``.

    Args:
        a, b: (H, W) uint8 grey frames.

    Returns:
        points: (T, 2) float32 patch centres in ``a``, pixels; displacements: (T, 2)
        float32, pixels, to the match in ``b``; ok: (T,) bool. ``T = grid ** 2``.
    """
    return template_matches_batch([(a, b)], frame_px=frame_px, patch_px=patch_px, grid=grid, min_ncc=min_ncc)[0]


def template_matches_batch(pairs: list[tuple[np.ndarray, np.ndarray]], *, frame_px: int, patch_px: int, grid: int,
                           min_ncc: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``template_matches`` of each ``(a, b)`` in ``pairs`` (frames of any sizes).

    One batched matrix product (torch, on the calling thread's torch threads) scores
    every patch of every pair against every window of its second frame: a loop of
    ``cv2.matchTemplate`` calls cost ~15 calls of Python and OpenCV overhead per pair.
    """
    if not pairs:
        return []
    m = frame_px - patch_px + 1  # window positions per axis
    starts = np.linspace(0, frame_px - patch_px, grid).round().astype(int)
    ys, xs = np.meshgrid(starts, starts, indexing="ij")
    ys, xs = ys.ravel(), xs.ravel()
    offs = np.arange(patch_px)
    small = lambda img: cv2.resize(img, (frame_px, frame_px), interpolation=cv2.INTER_AREA)
    a2 = np.stack([small(a) for a, _ in pairs])  # (P, f, f)
    b2 = np.stack([small(b) for _, b in pairs])
    patches = a2[:, (ys[:, None] + offs)[:, :, None], (xs[:, None] + offs)[:, None, :]]  # (P, T, t, t)
    patches = patches.reshape(len(pairs), len(ys), -1)
    textured = patches.std(axis=2) >= MIN_PATCH_STD  # a flat patch would match anywhere
    win = torch.from_numpy(np.ascontiguousarray(sliding_window_view(b2, (patch_px, patch_px), axis=(1, 2))))
    win = win.reshape(len(pairs), m * m, -1).to(torch.float32)
    win = win - win.mean(dim=2, keepdim=True)
    tpl = torch.from_numpy(patches).to(torch.float32)
    tpl = tpl - tpl.mean(dim=2, keepdim=True)
    den = win.norm(dim=2).unsqueeze(2) * tpl.norm(dim=2).unsqueeze(1)  # (P, m * m, T)
    ncc = torch.bmm(win, tpl.transpose(1, 2))
    ncc = torch.where(den > 1e-3, ncc / den.clamp_min(1e-3), torch.zeros_like(ncc))
    score_t, best_t = ncc.max(dim=1)  # (P, T): the first best window, as cv2.minMaxLoc
    score, best = score_t.numpy(), best_t.numpy()
    out = []
    for k, (a, _) in enumerate(pairs):
        height, width = a.shape
        kx, ky = width / frame_px, height / frame_px
        pts = np.stack([(xs + patch_px / 2) * kx - 0.5, (ys + patch_px / 2) * ky - 0.5], axis=1).astype(np.float32)
        y1, x1 = np.divmod(best[k], m)
        disp = np.where(textured[k, :, None], np.stack([(x1 - xs) * kx, (y1 - ys) * ky], axis=1), 0.0)
        out.append((pts, disp.astype(np.float32), textured[k] & (score[k] >= min_ncc)))
    return out


_orb = threading.local()  # per-thread ORB detectors and matchers, created once per settings
ORB_PARAMS = {"nfeatures": 300, "scaleFactor": 1.2, "nlevels": 3, "edgeThreshold": 8, "patchSize": 15,
              "fastThreshold": 10}


def orb_tools(params: dict[str, Any]) -> tuple[cv2.ORB, cv2.BFMatcher]:
    """This thread's ORB detector for ``params`` (``cv2.ORB_create`` keywords) and its
    cross-checked Hamming brute-force matcher, created on a thread's first call with
    those settings: OpenCV's objects are not safe to share between threads."""
    key = tuple(sorted(params.items()))
    cache = getattr(_orb, "tools", None)
    if cache is None:
        cache = _orb.tools = {}
    if key not in cache:
        # OpenCV's stubs lack the ``ORB_create`` alias of ``ORB.create`` (the same factory at run time).
        cache[key] = (cv2.ORB_create(**params),  # type: ignore[attr-defined]
                      cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True))
    return cache[key]


def orb_matches(a: np.ndarray, b: np.ndarray,
                max_matches: int = ORB_MAX_MATCHES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ORB keypoint matches (cross-checked): rotation-invariant coarse correspondences.

    Args:
        a, b: (H, W) uint8 grey frames.

    Returns:
        points: (M, 2) float32 in ``a``; displacements: (M, 2) float32 to ``b``; ok: (M,)
        bool. ``M = max_matches``; rows past the matches found are padding (ok False).
    """
    orb, matcher = orb_tools(ORB_PARAMS)
    pts = np.zeros((max_matches, 2), np.float32)
    disp = np.zeros((max_matches, 2), np.float32)
    ok = np.zeros(max_matches, bool)
    k1, d1 = orb.detectAndCompute(a, None)
    k2, d2 = orb.detectAndCompute(b, None)
    if d1 is None or d2 is None:
        return pts, disp, ok
    found = sorted(matcher.match(d1, d2), key=lambda m: m.distance)[:max_matches]
    for i, m in enumerate(found):
        pts[i] = k1[m.queryIdx].pt
        disp[i] = np.subtract(k2[m.trainIdx].pt, k1[m.queryIdx].pt)
        ok[i] = True
    return pts, disp, ok


def shift_clusters_px(disp: np.ndarray, *, radius_px: float, min_shift_px: float,
                      max_candidates: int) -> list[tuple[int, int]]:
    """Whole-pixel global shifts (dx, dy): the means of the largest clusters of ``disp``.

    Args:
        disp: (T, 2) displacements, pixels (``template_matches``).
        radius_px: displacements closer than this vote together.
        min_shift_px: shorter shifts are left out (DIS finds them by itself).
        max_candidates: clusters to return, largest first.

    A hand or toy moving on its own forms its own cluster, so the caller tries each.
    """
    out: list[tuple[int, int]] = []
    v = np.asarray(disp, dtype=np.float64).reshape(-1, 2)
    while len(v) and len(out) < max_candidates:
        near = np.linalg.norm(v[:, None] - v[None], axis=-1) < radius_px
        i = int(near.sum(axis=1).argmax())
        dx, dy = v[near[i]].mean(axis=0)
        if np.hypot(dx, dy) >= min_shift_px:
            out.append((int(round(dx)), int(round(dy))))
        v = v[~near[i]]
    return out


def templates_agree(matches, H: np.ndarray | None, *, share: float, radius_px: float) -> bool:
    """True unless the template matches contradict the motion ``H`` (3, 3), a homography.

    Contradict: at least ``MIN_AGREEING_TEMPLATES`` templates matched, and fewer than
    ``share`` of them lie within
    ``radius_px`` of where ``H`` takes them (None, an unknown motion, always contradicts).
    DIS loses motion beyond ~25 px and then often settles on a small wrong rotation that
    explains its flow well; the templates see the large motion.
    """
    pts, disp, ok = matches
    if H is None:
        return False
    if ok.sum() < MIN_AGREEING_TEMPLATES:
        return True
    p = pts[ok].astype(np.float64)
    predicted = np.stack(warp_points_px(H, p[:, 0], p[:, 1]), axis=1) - p
    # A template the motion takes behind the camera (NaN) does not agree with it.
    return bool(np.mean(np.linalg.norm(predicted - disp[ok], axis=1) < radius_px) >= share)


def warp_points_px(H: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the homography ``H`` (3, 3) takes the pixels ``(x, y)`` (arrays of one shape).

    NaN where ``H`` takes a pixel to infinity or behind the camera (homogeneous ``z <= 0``;
    a rotation's homography ``K M K^-1`` keeps ``z > 0`` in view): a warp that divides by
    zero gives no position, which the fit then ignores (it drops non-finite vectors). A
    non-finite pixel has no position either.
    """
    finite = np.isfinite(x) & np.isfinite(y)
    x, y = np.where(finite, x, 0).astype(x.dtype, copy=False), np.where(finite, y, 0).astype(y.dtype, copy=False)
    z = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    ahead = finite & (z > 1e-6)
    zs = np.where(ahead, z, 1.0).astype(z.dtype)
    nan = np.array(np.nan, dtype=z.dtype)
    return (np.where(ahead, (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / zs, nan),
            np.where(ahead, (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / zs, nan))


def prealigned_flow(a: np.ndarray, b: np.ndarray, H: np.ndarray, method: str) -> np.ndarray:
    """(H, W, 2) float32 flow a -> b, computed as DIS flow from ``a`` to ``b`` warped by ``H``.

    Args:
        a, b: (H, W) uint8 grey frames.
        H: (3, 3) homography mapping ``a``'s pixels near where they appear in ``b``.
        method: ``hmbench.flow`` method.

    Returns:
        ``H(p + residual(p)) - p``: the residual flow to the warped frame carried back to
        ``b``'s pixels.
    """
    height, width = a.shape
    shift = np.allclose(H[2], [0.0, 0.0, 1.0]) and np.allclose(H[:2, :2], np.eye(2))
    if shift and np.allclose(H[:2, 2], np.round(H[:2, 2])):
        flags = cv2.INTER_NEAREST  # a whole-pixel shift: no resampling blur
    else:
        flags = cv2.INTER_LINEAR
    warped = cv2.warpPerspective(b, H, (width, height), flags=flags | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REPLICATE)
    res = hflow.dense_flow(a, warped, method)
    u, v = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    x, y = warp_points_px(H.astype(np.float32), u + res[..., 0], v + res[..., 1])
    out = np.empty_like(res)
    out[..., 0] = x - u
    out[..., 1] = y - v
    return out


def texture_weight(grey: np.ndarray, min_texture: float) -> np.ndarray:
    """(H, W) float32 in [0, 1]: ``min(1, lambda / min_texture)`` of (H, W) uint8 grey.

    ``lambda`` is the smaller eigenvalue of the 5 x 5 structure tensor (OpenCV's
    ``cornerMinEigenVal``, aperture 3): large at corners and texture, near 0 on flat
    regions and along straight edges (where flow is ambiguous).
    """
    lam = cv2.cornerMinEigenVal(grey, 5, ksize=3)  # the third positional argument is ``dst``
    return np.clip(lam / min_texture, 0.0, 1.0).astype(np.float32)


def photometric_agreement(a: np.ndarray, b: np.ndarray, tex: np.ndarray, H: np.ndarray | None, *,
                          window_px: int, min_ncc: float) -> float:
    """How well a motion aligns the frames: the texture-weighted share of matching pixels.

    ``b`` is warped onto ``a`` by the motion's homography ``H``; a pixel matches when the
    normalised cross-correlation of its ``window_px`` x ``window_px`` neighbourhoods exceeds
    ``min_ncc`` (insensitive to exposure changes, and smooth regions that a misalignment
    leaves similar do not pass for aligned).

    Args:
        a, b: (H, W) uint8 grey frames.
        tex: (H, W) float32 texture weights of ``a`` (``texture_weight``).
        H: (3, 3) first-frame pixels -> second-frame pixels, the motion's homography;
            None (an unknown motion) scores -1.

    Returns:
        The weighted share of ``a``'s pixels inside the warped ``b`` that match; 0 when
        less than ``MIN_OVERLAP_SHARE`` of ``a``'s texture stays in view.
    """
    return photometric_agreements(a, b, tex, [H], window_px=window_px, min_ncc=min_ncc)[0]


def photometric_agreements(a: np.ndarray, b: np.ndarray, tex: np.ndarray, Hs: list[np.ndarray | None], *,
                           window_px: int, min_ncc: float) -> list[float]:
    """``photometric_agreement`` of each motion in ``Hs`` for one pair; ``a``'s window
    statistics are computed once for all of them."""
    height, width = a.shape
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    x = a.astype(np.float32)
    box = lambda img: cv2.boxFilter(img, -1, (window_px, window_px), borderType=cv2.BORDER_REFLECT)
    mx = box(x)
    var_x = box(x * x) - mx * mx
    total = float(tex.sum())
    bf, ones = b.astype(np.float32), np.ones_like(b, np.float32)
    out = []
    for H in Hs:
        if H is None:
            out.append(-1.0)
            continue
        warped = cv2.warpPerspective(bf, H, (width, height), flags=flags, borderMode=cv2.BORDER_REPLICATE)
        inside = cv2.warpPerspective(ones, H, (width, height), flags=flags,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0.999
        my = box(warped)
        cov = box(x * warped) - mx * my
        var = var_x * (box(warped * warped) - my * my)
        ncc = cov / np.sqrt(np.maximum(var, 1e-6))
        overlap = float((tex * inside).sum())
        if overlap <= 0 or overlap < MIN_OVERLAP_SHARE * total:
            out.append(0.0)
            continue
        out.append(float((tex * (inside & (ncc > min_ncc))).sum()) / overlap)
    return out
