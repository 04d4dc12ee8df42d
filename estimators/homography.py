"""The paper's Camera Geometry baseline: ORB matches, a RANSAC homography, its rotation."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import cv2
import numpy as np

from hmbench import flow, geometry, threads
from hmbench.errors import HmbenchError
from hmbench.estimator import Estimator
from hmbench.option_schema import EstimatorOption
from hmbench.pair import Pair
from hmbench_estimators.image_matching import orb_tools
from hmbench_estimators.paper_table1 import TABLE1
from hmbench_estimators.reference_rates import ReferenceRates

#: The ORB settings, each an option ``orb_<suffix>``: (suffix, ``cv2.ORB_create`` keyword, default, least
#: value, meaning). The defaults suit 128x128 frames (see ``HomographyEstimator``).
_ORB_OPTIONS: tuple[tuple[str, str, int | float, int | float, str], ...] = (
    ("nfeatures", "nfeatures", 500, 1, "keypoints kept per frame"),
    ("scale_factor", "scaleFactor", 1.2, 1.0, "scale between pyramid levels (more than 1)"),
    ("nlevels", "nlevels", 3, 1, "pyramid levels"),
    ("edge_threshold", "edgeThreshold", 8, 0, "border without keypoints, pixels"),
    ("patch_size", "patchSize", 15, 2, "descriptor patch size, pixels"),
    ("fast_threshold", "fastThreshold", 10, 0, "FAST corner threshold, grey levels"),
)
OPTIONS = (
    EstimatorOption("min_matches", 12, "cross-checked ORB matches (and keypoints per frame) a pair needs, else NaN",
                    type="int", low=4),
    EstimatorOption("min_inliers", 10, "RANSAC inliers the homography needs, else NaN", type="int", low=4),
    EstimatorOption("ransac_reproj_px", 2.0, "RANSAC reprojection threshold, pixels", type="float", low=0.0,
                    low_open=True),
    *(EstimatorOption(f"orb_{suffix}", default, f"ORB: {meaning} (cv2.ORB_create {keyword})",
                      type="float" if isinstance(default, float) else "int", low=low,
                      low_open=isinstance(default, float))
      for suffix, keyword, default, low, meaning in _ORB_OPTIONS),
)


class HomographyEstimator(ReferenceRates, Estimator):
    """Rotation between the frames from a homography fitted to ORB matches (Sec. 4.2, [14]).

    Per pair: ORB keypoints on both grey frames, brute-force Hamming matching with cross
    check, ``cv2.findHomography`` with RANSAC, ``M = K^-1 H K``, scaled to det 1 and
    projected onto SO(3); speed = rotation angle / ``dt``. Pure rotation has no parallax,
    so its homography is exact whatever the depth of the scene.

    Convention: ``H`` maps first-frame pixels to second-frame pixels, which for a pure
    rotation is ``K R_rel^T K^-1`` (``hmbench.geometry.rotation_homography``), so the
    estimate of ``R_rel`` is the transpose of the projected ``M``.

    Options (``options``; ``--option homography.KEY=VALUE``): ``min_matches``, ``min_inliers``,
    ``ransac_reproj_px`` and the ORB settings ``orb_*``.

    NaN when there are fewer than ``min_matches`` cross-checked matches or fewer than
    ``min_inliers`` RANSAC inliers (a homography has 8 degrees of freedom: 4 points always
    fit one, so a handful of inliers proves nothing), or when the homography cannot be a
    camera rotation's (``is_rotation_homography``: not finite, singular, or folding the
    view, as a mirror does).

    The ORB settings (``orb_params``: a 15 px patch, 8 px border, 3 levels, FAST threshold
    10) suit 128x128 frames: OpenCV's defaults (31 px border and patch, 8 levels) leave
    almost no usable image at that size and find no keypoints on most pairs. Frames are
    used at the protocol's resolution, not upscaled. Measurements behind both choices:
    docs/estimators/baselines.md.
    """

    name = "homography"
    paper = TABLE1[name]
    version = "1"
    needs: ClassVar[frozenset[str]] = frozenset({"camera"})

    options = OPTIONS
    #: The ORB settings by default (``cv2.ORB_create`` keywords); the ``orb_*`` options change them.
    orb_params: ClassVar[dict[str, Any]] = {keyword: default for _, keyword, default, *_ in _ORB_OPTIONS}

    def __init__(self, **config: Any) -> None:
        """Keyword options: see ``options`` (``--option homography.KEY=VALUE``)."""
        opts = self.resolve_options(config)
        super().__init__(**{key: opts[key] for key in config})  # describe() names the given ones only
        self.min_matches: int = opts["min_matches"]
        self.min_inliers: int = opts["min_inliers"]
        self.ransac_reproj_px: float = float(opts["ransac_reproj_px"])
        self.orb_settings = {keyword: opts[f"orb_{suffix}"] for suffix, keyword, *_ in _ORB_OPTIONS}

    def estimate(self, pair: Pair) -> float:
        return float(self.estimate_batch([pair])[0])

    def estimate_batch(self, pairs: Sequence[Pair]) -> np.ndarray:
        """(B,) float64 deg/s; NaN where no trustworthy homography was found."""
        omega = self.estimate_angular_velocity_batch(pairs)
        return np.degrees(np.linalg.norm(omega, axis=1))

    def estimate_angular_velocity_batch(self, pairs: Sequence[Pair]) -> np.ndarray:
        """(B, 3) float64 rad/s, ``rotvec(R_rel) / dt`` in the first camera's frame; NaN rows if unknown."""
        if len(pairs) == 0:
            return np.zeros((0, 3), dtype=np.float64)
        rotvecs = threads.thread_map(self.relative_rotvec, list(pairs))
        dt_s = np.array([p.dt for p in pairs], dtype=np.float64)
        return np.stack(rotvecs) / dt_s[:, None]

    def relative_rotvec(self, pair: Pair) -> np.ndarray:
        """(3,) float64 rotation vector (rad) of ``R_rel`` for one pair; NaNs if unknown."""
        K = _camera_K(pair)
        H = self.homography(pair)
        if H is None:
            return np.full(3, np.nan)
        M = np.linalg.inv(K) @ H @ K
        det = np.linalg.det(M)
        if not np.isfinite(det) or abs(det) < 1e-12:
            return np.full(3, np.nan)
        R_rel_T = geometry.project_to_so3(M / np.cbrt(det))
        return geometry.matrix_to_rotvec(R_rel_T.T)

    def homography(self, pair: Pair) -> np.ndarray | None:
        """(3, 3) float64 homography, first-frame to second-frame pixels, or None if untrustworthy."""
        orb, matcher = orb_tools(self.orb_settings)
        k1, d1 = orb.detectAndCompute(flow.grey(pair.first), None)
        k2, d2 = orb.detectAndCompute(flow.grey(pair.second), None)
        if d1 is None or d2 is None or len(k1) < self.min_matches or len(k2) < self.min_matches:
            return None
        matches = matcher.match(d1, d2)
        if len(matches) < self.min_matches:
            return None
        p1 = np.array([k1[m.queryIdx].pt for m in matches], dtype=np.float32)
        p2 = np.array([k2[m.trainIdx].pt for m in matches], dtype=np.float32)
        H, inliers = cv2.findHomography(p1, p2, cv2.RANSAC, self.ransac_reproj_px)
        if H is None or inliers is None or int(inliers.sum()) < self.min_inliers:
            return None
        if not is_rotation_homography(H, p1[inliers.ravel() > 0]):
            return None
        return H


def is_rotation_homography(H: np.ndarray, points_px: np.ndarray) -> bool:
    """Whether ``H`` (3, 3) can be a camera rotation's homography at the first-frame pixels
    ``points_px`` (N, 2): finite, not singular, and keeping every point in front of the camera.

    ``H`` is known up to a scale of either sign, and the rotation is read off
    ``K^-1 H K / cbrt(det H)``; that takes the ray of a pixel ``x`` to one whose forward
    component has the sign of ``(H x)_z * det H``. Where it is negative the points land
    behind the camera: the view is folded (a mirror image, or a fit to wrong matches), and
    the nearest rotation would be an arbitrary answer.
    """
    if not np.all(np.isfinite(H)):
        return False
    det = float(np.linalg.det(H))
    if not np.isfinite(det) or abs(det) < 1e-12:
        return False
    p = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
    z = H[2, 0] * p[:, 0] + H[2, 1] * p[:, 1] + H[2, 2]
    return bool(np.all(z * det > 0))


def _camera_K(pair: Pair) -> np.ndarray:
    cam = pair.camera
    if cam is None:
        raise HmbenchError("homography needs camera intrinsics, but this pair has none",
                           hint="use a dataset that provides 'camera' (the runner skips such datasets for you)")
    if (cam.height, cam.width) != tuple(pair.first.shape[:2]):
        raise HmbenchError(f"camera is {cam.width}x{cam.height} but the frames are "
                           f"{pair.first.shape[1]}x{pair.first.shape[0]}",
                           hint="a dataset must rescale intrinsics with its frames (Camera.scaled)")
    return cam.K
