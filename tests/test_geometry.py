"""Rotation maths: round trips, the angle near 0 and pi, SO(3) projection, rotation homography/flow."""

import cv2
import numpy as np
import pytest

from hmbench import geometry as g
from hmbench.pair import Camera


def _random_rotvecs(n, seed=0, max_angle=np.pi):
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return axes * rng.uniform(0, max_angle, (n, 1))


def _is_rotation(R, tol=1e-12):
    return np.allclose(R.T @ R, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1) < tol


def test_rotvec_matrix_round_trip():
    for r in _random_rotvecs(200, max_angle=np.pi - 1e-3):
        R = g.rotvec_to_matrix(r)
        assert _is_rotation(R)
        np.testing.assert_allclose(g.matrix_to_rotvec(R), r, atol=1e-12)
        assert g.rotation_angle(R) == pytest.approx(np.linalg.norm(r), abs=1e-12)


def test_rotvec_known_matrix():
    # +90 degrees about z turns x into y.
    R = g.rotvec_to_matrix(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(g.skew(np.array([1.0, 2.0, 3.0])) @ [4.0, 5.0, 6.0], np.cross([1, 2, 3], [4, 5, 6]))


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-9, 1e-7, 1e-5, 1e-3])
def test_angle_near_zero(angle):
    r = np.array([0.6, -0.8, 0.0]) * angle
    R = g.rotvec_to_matrix(r)
    assert g.rotation_angle(R) == pytest.approx(angle, rel=1e-9, abs=1e-15)
    np.testing.assert_allclose(g.matrix_to_rotvec(R), r, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("gap", [0.0, 1e-12, 1e-9, 1e-7, 1e-6, 1e-5, 1e-3, 0.5])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_angle_near_pi(gap, sign):
    axis = sign * np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    r = axis * (np.pi - gap)
    R = g.rotvec_to_matrix(r)
    assert g.rotation_angle(R) == pytest.approx(np.pi - gap, abs=1e-12)
    r2 = g.matrix_to_rotvec(R)
    np.testing.assert_allclose(g.rotvec_to_matrix(r2), R, atol=1e-12)
    if gap > 1e-9:  # at pi itself the axis sign is arbitrary: both vectors are the same rotation
        np.testing.assert_allclose(r2, r, atol=1e-12)


def test_quaternion_round_trip():
    for r in _random_rotvecs(200, seed=1):
        R = g.rotvec_to_matrix(r)
        q = g.matrix_to_quat(R)
        assert q[0] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(g.quat_to_matrix(q), R, atol=1e-12)
        np.testing.assert_allclose(g.quat_to_matrix(-q), R, atol=1e-12)
        np.testing.assert_allclose(g.quat_to_matrix(3.0 * q), R, atol=1e-12)  # normalised on the way in
        # q = (cos(a/2), sin(a/2) axis)
        angle = np.linalg.norm(r)
        expected = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * r / angle])
        np.testing.assert_allclose(q, expected if expected[0] >= 0 else -expected, atol=1e-12)


def test_quaternion_every_branch():
    # Near-pi rotations about each axis exercise the largest-diagonal branches.
    for axis in np.eye(3):
        R = g.rotvec_to_matrix(axis * (np.pi - 1e-3))
        np.testing.assert_allclose(g.quat_to_matrix(g.matrix_to_quat(R)), R, atol=1e-12)


def test_project_to_so3():
    rng = np.random.default_rng(2)
    for r in _random_rotvecs(50, seed=2):
        R = g.rotvec_to_matrix(r)
        np.testing.assert_allclose(g.project_to_so3(R), R, atol=1e-12)
        np.testing.assert_allclose(g.project_to_so3(2.5 * R), R, atol=1e-12)
        noisy = g.project_to_so3(R + 1e-3 * rng.normal(size=(3, 3)))
        assert _is_rotation(noisy)
        assert g.rotation_angle(noisy.T @ R) < 5e-3
    # A reflection is not a rotation: the projection still has det +1.
    assert _is_rotation(g.project_to_so3(np.diag([1.0, 1.0, -1.0])))


def test_relative_rotation():
    R1, R2 = (g.rotvec_to_matrix(r) for r in _random_rotvecs(2, seed=3))
    R_rel = g.relative_rotation(R1, R2)
    np.testing.assert_allclose(R1 @ R_rel, R2, atol=1e-12)


def test_rotation_homography_maps_points():
    cam = Camera.from_fov(128, 96, 70.0)
    K = cam.K
    R_rel = g.rotvec_to_matrix(np.radians([4.0, -7.0, 3.0]))
    rng = np.random.default_rng(4)
    X_first = np.column_stack([rng.uniform(-1, 1, 20), rng.uniform(-1, 1, 20), rng.uniform(2, 10, 20)])
    X_second = X_first @ R_rel  # X_second = R_rel^T X_first, row-wise
    x1 = X_first @ K.T
    x2 = X_second @ K.T
    mapped = x1 @ g.rotation_homography(K, R_rel).T
    np.testing.assert_allclose(mapped[:, :2] / mapped[:, 2:], x2[:, :2] / x2[:, 2:], atol=1e-9)


def test_pivot_plane_homography_maps_a_plane_seen_from_a_camera_turning_about_a_pivot():
    K = Camera.from_fov(128, 96, 70.0).K
    R_rel = g.rotvec_to_matrix(np.radians([-6.0, 12.0, 3.0]))
    pivot_m, depth_m = np.array([0.0, 0.10, -0.09]), 2.5
    rng = np.random.default_rng(5)
    X_first = np.column_stack([rng.uniform(-1, 1, 20), rng.uniform(-1, 1, 20), np.full(20, depth_m)])
    X_second = (X_first - pivot_m) @ R_rel + pivot_m  # R_rel^T (X - pivot) + pivot, row-wise
    x2 = X_second @ K.T
    mapped = (X_first @ K.T) @ g.pivot_plane_homography(K, R_rel, pivot_m, 1.0 / depth_m).T
    np.testing.assert_allclose(mapped[:, :2] / mapped[:, 2:], x2[:, :2] / x2[:, 2:], atol=1e-9)
    # No pivot, or a plane at infinity: the pure rotation's homography.
    np.testing.assert_array_equal(g.pivot_plane_homography(K, R_rel, None, 0.4), g.rotation_homography(K, R_rel))
    np.testing.assert_array_equal(g.pivot_plane_homography(K, R_rel, pivot_m, 0.0), g.rotation_homography(K, R_rel))


def test_rotation_flow_matches_homography():
    cam = Camera.from_fov(64, 48, 70.0)
    R_rel = g.rotvec_to_matrix(np.radians([2.0, 5.0, -8.0]))
    flow = g.rotation_flow(cam.K, R_rel, cam.height, cam.width)
    assert flow.shape == (48, 64, 2) and flow.dtype == np.float32
    u, v = np.meshgrid(np.arange(64.0), np.arange(48.0))
    pts = np.stack([u, v], axis=-1).reshape(-1, 1, 2)
    mapped = cv2.perspectiveTransform(pts, g.rotation_homography(cam.K, R_rel)).reshape(48, 64, 2)
    np.testing.assert_allclose(flow, mapped - np.stack([u, v], axis=-1), atol=1e-4)


def test_rotation_flow_sign_convention():
    # The camera turns right (+yaw about y, camera-to-world): the scene moves left.
    cam = Camera.from_fov(65, 65, 70.0)
    theta = np.radians(3.0)
    flow = g.rotation_flow(cam.K, g.rotvec_to_matrix(np.array([0.0, theta, 0.0])), 65, 65)
    centre = flow[32, 32]
    assert centre[0] == pytest.approx(-cam.fx * np.tan(theta), rel=1e-5)
    assert centre[1] == pytest.approx(0.0, abs=1e-5)
    assert np.all(np.isfinite(flow))
    np.testing.assert_allclose(g.rotation_flow(cam.K, np.eye(3), 65, 65), 0.0, atol=1e-5)
