"""Rotation maths shared by datasets and estimators (numpy, float64).

Convention: camera axes x right, y down, z forward (OpenCV). A rotation vector ``r``
(rad) is axis * angle; ``R = exp([r]x)``. The relative rotation of a pair is
``R_rel = R_first^T @ R_second`` for camera-to-world orientations, so it is expressed in
the first camera's frame; a point's camera coordinates map as ``X_second = R_rel^T X_first``.
"""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """(3,) -> (3, 3) cross-product matrix."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotvec_to_matrix(r: np.ndarray) -> np.ndarray:
    """(3,) rotation vector (rad) -> (3, 3) rotation matrix (Rodrigues)."""
    r = np.asarray(r, dtype=np.float64)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        return np.eye(3) + skew(r)
    k = skew(r / theta)
    return np.eye(3) + np.sin(theta) * k + (1.0 - np.cos(theta)) * (k @ k)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> (3,) rotation vector (rad), stable near 0 and pi."""
    R = np.asarray(R, dtype=np.float64)
    w = _vee_antisymmetric(R)  # 2 sin(angle) axis
    angle = rotation_angle(R)
    if angle < 1e-8:
        return w / 2.0
    if angle > np.pi / 2:
        # The antisymmetric part shrinks towards pi; read the axis off the symmetric part,
        # (R + R^T) / 2 = cos(angle) I + (1 - cos(angle)) axis axis^T, and its sign off w.
        c = np.cos(angle)
        m = ((R + R.T) / 2.0 - c * np.eye(3)) / (1.0 - c)
        axis = m[np.argmax(np.diag(m))]
        axis = axis / np.linalg.norm(axis)
        if axis @ w < 0:
            axis = -axis
        return axis * angle
    return w / np.linalg.norm(w) * angle


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad, in [0, pi]) of a rotation matrix."""
    R = np.asarray(R, dtype=np.float64)
    # atan2 of sine and cosine keeps full precision near 0 and pi, where arccos does not.
    sin = np.linalg.norm(_vee_antisymmetric(R)) / 2.0
    cos = (np.trace(R) - 1.0) / 2.0
    return float(np.arctan2(sin, cos))


def _vee_antisymmetric(R: np.ndarray) -> np.ndarray:
    """(3,) vector of ``R - R^T``: ``2 sin(angle) axis`` for a rotation matrix."""
    return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """The rotation matrix nearest (Frobenius) to a 3x3 matrix, via SVD, with det +1."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(4,) quaternion ``(w, x, y, z)`` (normalised here) -> (3, 3) rotation matrix."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> (4,) unit quaternion ``(w, x, y, z)`` with w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k]) * 2
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def relative_rotation(R_first: np.ndarray, R_second: np.ndarray) -> np.ndarray:
    """Relative rotation (first camera frame) between two camera-to-world orientations."""
    return np.asarray(R_first).T @ np.asarray(R_second)


def rotation_homography(K: np.ndarray, R_rel: np.ndarray) -> np.ndarray:
    """(3, 3) homography mapping first-frame pixels to second-frame pixels for pure rotation.

    ``x_second ~ K R_rel^T K^-1 x_first`` (see the module's convention).
    """
    return K @ np.asarray(R_rel).T @ np.linalg.inv(K)


def pivot_plane_homography(K: np.ndarray, R_rel: np.ndarray, pivot_m: np.ndarray | None,
                           scene_inverse_depth_m: float) -> np.ndarray:
    """(3, 3) homography mapping first-frame pixels to second-frame pixels for a camera that
    turns by ``R_rel`` about ``pivot_m`` while viewing a fronto-parallel plane.

    A head camera turns about the neck, ``pivot_m`` (3,) metres in the first camera's
    frame, so it also translates: ``X_second = M X_first + t`` with ``M = R_rel^T`` and
    ``t = (I - M) pivot_m``. For points on the plane ``z = 1 / scene_inverse_depth_m``
    (1/m) that is ``x_second ~ K (M + scene_inverse_depth_m t e_z^T) K^-1 x_first``: the
    numpy twin of ``hmbench_estimators.rotation_fit``'s model with one scene depth. With
    no pivot or an inverse depth of 0 (a plane at infinity) it is ``rotation_homography``.
    """
    M = np.asarray(R_rel).T
    if pivot_m is not None and scene_inverse_depth_m > 0:
        pivot = np.asarray(pivot_m, dtype=float)
        M = M + scene_inverse_depth_m * np.outer(pivot - M @ pivot, [0.0, 0.0, 1.0])
    return K @ M @ np.linalg.inv(K)


def rotation_flow(K: np.ndarray, R_rel: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W, 2) float32 pixel flow first -> second induced by a pure camera rotation."""
    H = rotation_homography(K, R_rel)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pts = np.stack([u, v, np.ones_like(u)], axis=-1) @ H.T
    uv2 = pts[..., :2] / pts[..., 2:3]
    return (uv2 - np.stack([u, v], axis=-1)).astype(np.float32)
