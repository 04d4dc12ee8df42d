"""Clock alignment: the offset between video and sensor clocks, from how fast the image turns.

The image's rotation between consecutive frames is fitted to dense optical flow (DIS); its
speed is correlated with the sensor's rotation speed over the same frame intervals, for
every candidate offset in a window. The best offset is where the correlation peaks.

Confidence: ``correlation`` is Pearson's r at the peak (how well the two speed curves
agree) and ``margin`` its lead over the best other local peak (how unambiguous the peak
is). ``verdict`` is "good" (r >= 0.8 and margin >= 0.1), "weak" (r >= 0.5) or "unreliable".
Speeds, not vectors, are compared, so a wrong axis order cannot spoil the estimate.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmbench.flow import dense_flow
from hmbench.pair import Camera
from hmbench_datasets.recording.recording import Recording


def flow_rotation(flow: np.ndarray, camera: Camera, step: int = 4, iterations: int = 4) -> np.ndarray:
    """The camera rotation that best explains a flow field, as a rotation vector (rad).

    Args:
        flow: (H, W, 2) float32 pixels, first -> second (``hmbench.flow.dense_flow``).
        camera: intrinsics at (W, H).
        step: use every ``step``-th pixel in each direction.
        iterations: reweighting rounds (Cauchy weights, 1 px scale) against moving objects.

    Returns:
        (3,) rotvec of ``R_rel = R_first^T R_second`` (first camera frame, ``hmbench.geometry``).

    Bearings ``b = K^-1 [u, v, 1]`` normalised satisfy ``b_second = R_rel^T b_first`` for a
    pure rotation; the weighted least-squares rotation has a closed form (Kabsch).
    """
    H, W = flow.shape[:2]
    v, u = np.mgrid[0:H:step, 0:W:step].astype(np.float64)
    f = flow[::step, ::step].astype(np.float64)
    Kinv = np.linalg.inv(camera.K)

    def bearings(uu: np.ndarray, vv: np.ndarray) -> np.ndarray:
        x = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1) @ Kinv.T
        return x / np.linalg.norm(x, axis=1, keepdims=True)

    b1, b2 = bearings(u, v), bearings(u + f[..., 0], v + f[..., 1])
    w = np.ones(b1.shape[0])
    Q = np.eye(3)
    for _ in range(iterations):
        U, _, Vt = np.linalg.svd((b1 * w[:, None]).T @ b2)
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
        Q = Vt.T @ D @ U.T  # b2 ~ Q b1, Q = R_rel^T
        err_px = np.linalg.norm(b2 - b1 @ Q.T, axis=1) * camera.fx
        w = 1.0 / (1.0 + err_px ** 2)
    from hmbench.geometry import matrix_to_rotvec

    return matrix_to_rotvec(Q.T)


def image_rotation_speeds(rec: Recording, *, width: int = 160, step: int = 1, start_s: float = 0.0,
                          duration_s: float | None = 60.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotation speed of the image between frames ``step`` apart, from optical flow.

    Returns:
        t0_s, t1_s: (M,) frame times (video clock); speed_rad_s: (M,) fitted rotation angle / dt.
    """
    w0, h0 = rec.frames.size
    height = max(8, int(round(width * h0 / w0)))
    camera = (rec.camera if rec.camera is not None else Camera.from_fov(w0, h0, 90.0)).scaled(width, height)
    t0s, t1s, speeds = [], [], []
    for t0, t1, first, second in frame_pairs(rec, width, height, step, start_s, duration_s):
        t0s.append(t0)
        t1s.append(t1)
        speeds.append(np.linalg.norm(flow_rotation(dense_flow(first, second), camera)) / (t1 - t0))
    return np.asarray(t0s), np.asarray(t1s), np.asarray(speeds)


def frame_pairs(rec: Recording, width: int, height: int, step: int, start_s: float,
                duration_s: float | None) -> Iterator[tuple[float, float, np.ndarray, np.ndarray]]:
    """Frames ``step`` apart from ``start_s`` for ``duration_s`` (None: to the end), decoded once each.

    Yields:
        t0_s, t1_s (video clock) and the two (height, width, 3) uint8 RGB frames.
    """
    t = rec.frames.times_s
    end = np.inf if duration_s is None else start_s + duration_s
    idx = np.nonzero((t >= start_s) & (t <= end))[0]
    previous: dict[int, np.ndarray] = {}
    for i, rgb in rec.frames.iter_frames(idx, width, height):
        previous[i] = rgb
        if i - step in previous:
            yield float(t[i - step]), float(t[i]), previous.pop(i - step), rgb


@dataclass
class SyncResult:
    """An offset estimate. ``offset_s`` is the manifest's ``time_offset_s`` (``t_video = t_sensor - offset``)."""

    name: str
    offset_s: float
    current_offset_s: float
    correlation: float
    margin: float
    verdict: str
    pairs: int
    offsets_s: np.ndarray
    curve: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {"recording": self.name, "offset_s": round(float(self.offset_s), 4),
                "current_offset_s": float(self.current_offset_s), "correlation": round(float(self.correlation), 3),
                "margin": round(float(self.margin), 3), "verdict": self.verdict, "pairs": int(self.pairs)}


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    den = np.sqrt(np.sum(a * a) * np.sum(b * b))
    return float(np.sum(a * b) / den) if den > 0 else 0.0


def correlation_curve(rec: Recording, t0_s: np.ndarray, t1_s: np.ndarray, speed_rad_s: np.ndarray,
                      offsets_s: np.ndarray) -> np.ndarray:
    """Pearson r between image and sensor speeds for each candidate total offset (NaN where too few pairs)."""
    track = rec.track
    if track is None:
        raise ValueError(f"{rec.name} has no sensor track to align the video with")
    dt = t1_s - t0_s
    out = np.full(offsets_s.size, np.nan)
    for k, off in enumerate(offsets_s):
        shift = off - rec.time_offset_s  # the track is on the clock of the current offset
        a, b = t0_s + shift, t1_s + shift
        seg0, seg1 = track.segment(a), track.segment(b)
        ok = (seg0 >= 0) & (seg0 == seg1)
        if ok.sum() < max(10, 0.5 * ok.size):
            continue
        sensor = np.linalg.norm(track.relative_rotvec(a[ok], b[ok]), axis=1) / dt[ok]
        out[k] = _pearson(speed_rad_s[ok], sensor)
    return out


def estimate_offset(rec: Recording, *, max_offset_s: float = 1.0, resolution_s: float = 0.002,
                    start_s: float = 0.0, duration_s: float | None = 60.0, width: int = 160) -> SyncResult:
    """Estimate ``time_offset_s`` for a recording within ``current +- max_offset_s``."""
    t0, t1, speed = image_rotation_speeds(rec, width=width, start_s=start_s, duration_s=duration_s)
    centre = rec.time_offset_s
    offsets = centre + np.arange(-max_offset_s, max_offset_s + resolution_s / 2, resolution_s)
    curve = correlation_curve(rec, t0, t1, speed, offsets) if t0.size else np.full(offsets.size, np.nan)
    if not np.any(np.isfinite(curve)):
        return SyncResult(rec.name, centre, centre, 0.0, 0.0, "unreliable", int(t0.size), offsets, curve)
    c = np.where(np.isfinite(curve), curve, -np.inf)
    k = int(np.argmax(c))
    best = float(offsets[k])
    if 0 < k < c.size - 1 and np.isfinite(c[k - 1]) and np.isfinite(c[k + 1]):
        den = c[k - 1] - 2 * c[k] + c[k + 1]
        if den < 0:
            best += 0.5 * (c[k - 1] - c[k + 1]) / den * resolution_s
    peaks = [i for i in range(1, c.size - 1) if c[i] >= c[i - 1] and c[i] >= c[i + 1] and np.isfinite(c[i])]
    # Other peaks: local maxima separated from the best by a dip of the curve.
    others = []
    for i in peaks:
        lo, hi = sorted((i, k))
        if i != k and np.nanmin(c[lo:hi + 1]) < min(c[i], c[k]) - 0.02:
            others.append(c[i])
    runner_up = max(others) if others else float(np.nanmin(curve))
    r = float(c[k])
    margin = r - float(runner_up)
    verdict = "good" if r >= 0.8 and margin >= 0.1 else ("weak" if r >= 0.5 else "unreliable")
    return SyncResult(rec.name, best, centre, r, margin, verdict, int(t0.size), offsets, curve)
