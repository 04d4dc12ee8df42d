"""Focal length from a recording's own gyro: the scale that maps the sensor's rotation onto the flow.

A pure rotation ``R_rel`` moves first-frame pixels to ``K R_rel^T K^-1 x`` in the second
frame (``hmbench.geometry.rotation_homography``). The sensor gives ``R_rel`` for every frame
pair (on the video clock, in the camera frame); dense optical flow gives where the pixels
went. The focal length (square pixels, principal point at the recording's own or the image
centre) is the one whose predicted motion agrees best with the flow: a robust cost, summed
over the pairs that turn enough, is minimised over the horizontal field of view.

Roll (about the optical axis) moves the image the same way whatever the focal length, and a
still camera moves it not at all, so only pitch and yaw inform the fit: ``fit_focal_length``
says when the recording turns too little, or almost only about the optical axis.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmbench.flow import dense_flow
from hmbench.geometry import pivot_plane_homography, rotation_homography, rotvec_to_matrix
from hmbench.pair import Camera
from hmbench_datasets.recording.manifest import FITTED_SOURCE
from hmbench_datasets.recording.recording import Recording
from hmbench_datasets.recording.sync import frame_pairs

#: Horizontal fields of view searched, degrees: from a long lens to a fisheye's pinhole part.
HFOV_RANGE_DEG = (20.0, 170.0)
#: Residuals beyond this many pixels (at the working width) count no more: hands, toys, flow errors.
ROBUST_CUTOFF_PX = 2.0
#: A pair informs the fit when its pitch/yaw rotation is at least this large.
MIN_PAIR_TURN_DEG = 0.5
#: The fit needs this many informative pairs and this much pitch/yaw in total.
MIN_PAIRS = 8
MIN_TOTAL_TURN_DEG = 10.0
#: Below this share of the motion in pitch/yaw (the rest roll), the fit is refused as one-axis.
MIN_PITCH_YAW_SHARE = 0.3


@dataclass
class FocalFit:
    """A focal-length estimate for one recording.

    Attributes:
        name: the recording.
        verdict: ``"good"``, ``"weak"`` (the cost curve is shallow), ``"too little motion"``
            or ``"mostly roll"`` (no estimate then: ``camera`` is None).
        camera: the fitted intrinsics at the recording's frame size, or None.
        hfov_deg: its horizontal field of view (NaN without an estimate).
        pairs: informative pairs used; turn_deg: their summed pitch/yaw rotation, degrees.
        pitch_yaw_share: pitch/yaw rotation over all rotation of the pairs considered.
        sharpness: relative rise of the cost 10 % away from the best focal length (how
            well the data pin it down).
        curve_hfov_deg, curve_cost: the cost over the searched fields of view.
    """

    name: str
    verdict: str
    camera: Camera | None
    hfov_deg: float
    pairs: int
    turn_deg: float
    pitch_yaw_share: float
    sharpness: float
    curve_hfov_deg: np.ndarray
    curve_cost: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        cam = self.camera
        return {"recording": self.name, "verdict": self.verdict,
                "hfov_deg": None if cam is None else round(self.hfov_deg, 3),
                "fx_px": None if cam is None else round(cam.fx, 3), "pairs": self.pairs,
                "turn_deg": round(self.turn_deg, 2), "pitch_yaw_share": round(self.pitch_yaw_share, 3),
                "sharpness": round(self.sharpness, 4)}


def fit_focal_length(rec: Recording, *, width: int = 320, step: int = 2, start_s: float = 0.0,
                     duration_s: float | None = 60.0, offset_shift_s: float = 0.0,
                     grid_px: int = 8, pivot_m: tuple[float, float, float] | None = None,
                     scene_distance_m: float = 3.0) -> FocalFit:
    """Fit the focal length of ``rec`` from its frames and its sensor track.

    Args:
        rec: a recording with a sensor track (``rec.track``); its camera, if any, gives
            only the principal point.
        width: frames are resized to this width for the flow (the aspect kept).
        step: pairs are frames ``step`` apart.
        start_s, duration_s: the stretch of video used (None: to the end).
        offset_shift_s: added to the video times before reading the track (a clock offset
            found after the track was built, e.g. by ``sync.estimate_offset``).
        grid_px: flow is compared every ``grid_px`` pixels.

    Returns:
        A ``FocalFit``; without an estimate when the motion cannot fix the focal length.
    """
    w0, h0 = rec.frames.size
    height = max(8, int(round(width * h0 / w0)))
    s = width / w0
    cx, cy = ((rec.camera.cx + 0.5) * s - 0.5, (rec.camera.cy + 0.5) * (height / h0) - 0.5) if rec.camera else \
        ((width - 1) / 2.0, (height - 1) / 2.0)
    flows, rotations, considered = _pairs(rec, width, height, step, start_s, duration_s, offset_shift_s)
    pitch_yaw = np.array([np.degrees(np.hypot(r[0], r[1])) for r in considered])
    roll = np.array([np.degrees(abs(r[2])) for r in considered])
    share = float(pitch_yaw.sum() / max(pitch_yaw.sum() + roll.sum(), 1e-12))
    turn = float(sum(np.degrees(np.hypot(r[0], r[1])) for r in rotations))
    hfovs = np.linspace(*HFOV_RANGE_DEG, 151)

    def nothing(verdict: str) -> FocalFit:
        return FocalFit(rec.name, verdict, None, float("nan"), len(rotations), turn, share, 0.0, hfovs,
                        np.full(hfovs.size, np.nan))

    if share < MIN_PITCH_YAW_SHARE and pitch_yaw.sum() + roll.sum() >= MIN_TOTAL_TURN_DEG:
        return nothing("mostly roll")  # it turns, but about the optical axis
    if len(rotations) < MIN_PAIRS or turn < MIN_TOTAL_TURN_DEG:
        return nothing("too little motion")
    v, u = np.mgrid[grid_px // 2:height:grid_px, grid_px // 2:width:grid_px].astype(np.float64)
    points = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)  # (P, 3) homogeneous pixels
    targets = [points[:, :2] + f[v.astype(int).ravel(), u.astype(int).ravel()] for f in flows]

    def cost(hfov_deg: float) -> float:
        fx = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        K = np.array([[fx, 0.0, cx], [0.0, fx, cy], [0.0, 0.0, 1.0]])
        total = 0.0
        for R, target in zip(rotations, targets):
            R_rel = rotvec_to_matrix(R)
            H = rotation_homography(K, R_rel) if pivot_m is None else \
                pivot_plane_homography(K, R_rel, np.asarray(pivot_m), 1.0 / scene_distance_m)
            q = points @ H.T
            ok = q[:, 2] > 1e-9
            e2 = np.sum((q[ok, :2] / q[ok, 2:3] - target[ok]) ** 2, axis=1)
            total += float(np.sum(np.minimum(e2, ROBUST_CUTOFF_PX ** 2))) + ROBUST_CUTOFF_PX ** 2 * int((~ok).sum())
        return total / (len(rotations) * len(points))

    curve = np.array([cost(h) for h in hfovs])
    best = _golden_minimum(cost, hfovs, curve)
    fx_best = (width / 2.0) / np.tan(np.radians(best) / 2.0)
    near = [cost(float(np.degrees(2 * np.arctan(width / 2.0 / (fx_best * k))))) for k in (0.9, 1.1)]
    sharpness = float(min(near) / max(cost(best), 1e-12) - 1.0)
    camera = Camera.from_fov(w0, h0, best)
    if rec.camera is not None:  # keep the recording's own principal point
        camera = Camera(camera.fx, camera.fy, rec.camera.cx, rec.camera.cy, w0, h0)
    verdict = "good" if sharpness >= 0.05 else "weak"
    return FocalFit(rec.name, verdict, camera, best, len(rotations), turn, share, sharpness, hfovs, curve)


def _pairs(rec: Recording, width: int, height: int, step: int, start_s: float, duration_s: float | None,
           offset_shift_s: float) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Flows and sensor rotations of the informative frame pairs, and every considered rotation.

    Returns:
        flows: (H, W, 2) float32 each; rotations: (3,) rotvecs of ``R_rel`` (camera frame)
        of the pairs that turn at least ``MIN_PAIR_TURN_DEG`` in pitch/yaw; considered:
        the rotvecs of every pair inside the sensor track.
    """
    if rec.track is None:
        raise ValueError(f"{rec.name} has no sensor track to fit a camera to")
    flows, rotations, considered = [], [], []
    for t0, t1, first, second in frame_pairs(rec, width, height, step, start_s, duration_s):
        a, b = np.array([t0 + offset_shift_s]), np.array([t1 + offset_shift_s])
        if rec.track.segment(a)[0] < 0 or rec.track.segment(a)[0] != rec.track.segment(b)[0]:
            continue
        r = rec.track.relative_rotvec(a, b)[0]
        considered.append(r)
        if np.degrees(np.hypot(r[0], r[1])) >= MIN_PAIR_TURN_DEG:
            flows.append(dense_flow(first, second))
            rotations.append(r)
    return flows, rotations, considered


def _golden_minimum(cost: Callable[[float], float], grid: np.ndarray, values: np.ndarray,
                    iterations: int = 30) -> float:
    """The minimum of ``cost`` near the best grid point, by golden-section search between its neighbours."""
    k = int(np.nanargmin(values))
    lo, hi = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, grid.size - 1)])
    ratio = (np.sqrt(5.0) - 1.0) / 2.0
    c, d = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    fc, fd = cost(c), cost(d)
    for _ in range(iterations):
        if fc < fd:
            hi, d, fd = d, c, fc
            c = hi - ratio * (hi - lo)
            fc = cost(c)
        else:
            lo, c, fc = c, d, fd
            d = lo + ratio * (hi - lo)
            fd = cost(d)
    return 0.5 * (lo + hi)


def camera_json(fit: FocalFit) -> dict[str, Any]:
    """What ``--write`` stores: the intrinsics (pixels, at the frame size) and how they were made."""
    cam = fit.camera
    if cam is None:
        raise ValueError(f"{fit.name}: no fitted camera to write ({fit.verdict})")
    return {"width": cam.width, "height": cam.height, "fx": round(cam.fx, 4), "fy": round(cam.fy, 4),
            "cx": round(cam.cx, 4), "cy": round(cam.cy, 4), "hfov_deg": round(fit.hfov_deg, 3),
            "source": f"{FITTED_SOURCE} ({fit.pairs} pairs, {fit.turn_deg:.0f} degrees of pitch and yaw)"}
