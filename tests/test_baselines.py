"""The paper's baselines: zero, linear regression on the flow mode, ORB + RANSAC homography."""

import json

import cv2
import numpy as np
import pytest

from hmbench import geometry
from hmbench.errors import HmbenchError
from hmbench.pair import Pair
from hmbench_estimators.homography import HomographyEstimator, is_rotation_homography
from hmbench_estimators.linreg import LinearRegressionEstimator
from hmbench_estimators.zero import ZeroEstimator
from tests.helpers_images import DT_S, RotatingScene, camera, random_pairs, shifted_pair

SLOPE_DEG_PER_PX, INTERCEPT_DEG = 0.6, 1.5


def _line_pairs(shifts, dt_s=DT_S):
    """Pairs moving by whole pixels, with truth on a known line of the shift (degrees per Δt)."""
    return [shifted_pair((s, 0) if i % 2 else (0, -s), seed=i, dt_s=dt_s,
                         truth_deg_s=(SLOPE_DEG_PER_PX * s + INTERCEPT_DEG) / dt_s)
            for i, s in enumerate(shifts)]


@pytest.fixture(scope="module")
def fitted_linreg():
    est = LinearRegressionEstimator()
    est.fit(p for p in _line_pairs([0, 1, 2, 3, 5, 8, 2, 3]))  # a generator: iterated once
    return est


def test_zero():
    pairs = random_pairs(3)
    out = ZeroEstimator().estimate_batch(pairs)
    assert out.dtype == np.float64 and out.shape == (3,) and np.all(out == 0.0)
    assert ZeroEstimator().estimate(pairs[0]) == 0.0
    assert ZeroEstimator().estimate_batch([]).shape == (0,)


def test_linreg_fits_a_known_line(fitted_linreg):
    assert fitted_linreg.slope_deg_per_px == pytest.approx(SLOPE_DEG_PER_PX, abs=1e-9)
    assert fitted_linreg.intercept_deg == pytest.approx(INTERCEPT_DEG, abs=1e-9)
    assert fitted_linreg.n_train == 8
    # Predictions are deg/s, so the same motion over a shorter dt is a faster head.
    for dt_s in (DT_S, DT_S / 2):
        pairs = _line_pairs([4, 6], dt_s=dt_s)
        np.testing.assert_allclose(fitted_linreg.estimate_batch(pairs), [p.truth for p in pairs], rtol=1e-9)
    assert fitted_linreg.estimate(pairs[0]) == pytest.approx(pairs[0].truth)


def test_linreg_state_round_trips(fitted_linreg):
    state = json.loads(json.dumps(fitted_linreg.state()))
    assert state["flow_method"] == "dis"
    restored = LinearRegressionEstimator()
    restored.set_state(state)
    assert restored.state() == fitted_linreg.state()
    pairs = _line_pairs([1, 7])
    np.testing.assert_array_equal(restored.estimate_batch(pairs), fitted_linreg.estimate_batch(pairs))


def test_linreg_state_carries_the_flow_method():
    est = LinearRegressionEstimator()
    est.set_state({"flow_method": "dis-fast", "slope_deg_per_px": 1.0, "intercept_deg": 0.0})
    assert est.flow_method == "dis-fast" and est.describe()["config"]["flow_method"] == "dis-fast"
    assert est.estimate(shifted_pair((3, 0))) == pytest.approx(3.0 / DT_S)


def test_linreg_never_predicts_negative_speeds():
    est = LinearRegressionEstimator()
    est.set_state({"flow_method": "dis", "slope_deg_per_px": 1.0, "intercept_deg": -2.0})
    np.testing.assert_array_equal(est.estimate_batch([shifted_pair((0, 0)), shifted_pair((1, 0))]), [0.0, 0.0])


def test_linreg_answers_a_batch_of_mixed_frame_sizes(fitted_linreg):
    """Each pair's flow at its own size (a batch of flows once had to share one, and raised)."""
    pairs = [shifted_pair((3, 0)), shifted_pair((0, 2), size_px=64), shifted_pair((5, 0), seed=1)]
    np.testing.assert_array_equal(fitted_linreg.estimate_batch(pairs), [fitted_linreg.estimate(p) for p in pairs])


def test_unfitted_linreg_raises():
    with pytest.raises(HmbenchError, match="not been fitted") as info:
        LinearRegressionEstimator().estimate_batch(random_pairs(1))
    assert info.value.hint
    assert LinearRegressionEstimator().state() == {}


def test_linreg_fit_needs_two_distinct_modes():
    with pytest.raises(HmbenchError, match="two distinct flow modes"):
        LinearRegressionEstimator().fit(_line_pairs([3, 3, 3]))
    with pytest.raises(HmbenchError, match="empty"):
        LinearRegressionEstimator().fit([])


def test_linreg_fit_needs_truth():
    pair = shifted_pair((1, 0))
    with pytest.raises(HmbenchError, match="ground truth"):
        LinearRegressionEstimator().fit([pair])


@pytest.mark.parametrize("bad", [{}, {"flow_method": "dis"}, {"flow_method": "dis", "slope_deg_per_px": "x",
                                                                "intercept_deg": 0}])
def test_linreg_rejects_a_bad_state(bad):
    with pytest.raises(HmbenchError, match="state"):
        LinearRegressionEstimator().set_state(bad)


def test_linreg_rejects_an_unknown_flow_method():
    with pytest.raises(HmbenchError, match="unknown flow method") as info:
        LinearRegressionEstimator(flow_method="raft")
    assert "dis" in info.value.hint


def test_linreg_on_rotations():
    train, test = random_pairs(48, max_deg_per_dt=12, seed=5), random_pairs(16, max_deg_per_dt=12, seed=6)
    est = LinearRegressionEstimator()
    est.fit(train)
    truth_deg = np.array([p.truth for p in test]) * DT_S
    err_deg = np.abs(est.estimate_batch(test) * DT_S - truth_deg)
    assert np.median(err_deg) < 2.0
    # Near the centre a degree of rotation moves a 128 px, 70 degree camera by ~1.6 px.
    assert 0.4 < est.slope_deg_per_px < 0.8


ROTATIONS_DEG = [(0, 5, 0), (-8, 0, 0), (0, 0, 10), (3, 4, -5), (-6, -9, 2), (0, 0, 0), (0.5, -0.5, 0)]


@pytest.fixture(scope="module")
def scene():
    return RotatingScene(seed=7)


@pytest.mark.parametrize("rotvec_deg", ROTATIONS_DEG)
def test_homography_recovers_known_rotations(scene, rotvec_deg):
    pair = scene.pair(np.radians(rotvec_deg), base_rotvec_rad=np.radians([2.0, -1.0, 3.0]))
    est = HomographyEstimator()
    speed = est.estimate_batch([pair])
    assert speed.shape == (1,) and speed.dtype == np.float64
    assert abs(speed[0] - pair.truth) * DT_S < 0.5
    omega = est.estimate_angular_velocity_batch([pair])
    assert omega.shape == (1, 3)
    np.testing.assert_allclose(np.degrees(omega[0]) * DT_S, rotvec_deg, atol=0.5)
    assert est.estimate(pair) == pytest.approx(speed[0])


def test_homography_on_random_rotations():
    pairs = random_pairs(24, max_deg_per_dt=20, seed=8)
    out = HomographyEstimator().estimate_batch(pairs)
    err_deg = np.abs(out - [p.truth for p in pairs]) * DT_S
    # Margins well below what these pairs get: which of them falls just outside 0.5 degrees
    # depends on OpenCV's rounding of keypoints.
    assert np.mean(np.isfinite(out)) >= 0.9
    assert np.nanmedian(err_deg) < 0.3 and np.mean(err_deg < 0.5) >= 0.8


def test_homography_nan_on_a_blank_image(scene):
    textured = scene.pair(np.radians([0, 3, 0]))
    blank = np.full((128, 128, 3), 128, np.uint8)
    blank_pair = Pair(first=blank, second=blank.copy(), dt=DT_S, camera=textured.camera)
    out = HomographyEstimator().estimate_batch([blank_pair, textured, blank_pair])
    assert np.isnan(out[0]) and np.isnan(out[2]) and np.isfinite(out[1])
    omega = HomographyEstimator().estimate_angular_velocity_batch([blank_pair])
    assert np.all(np.isnan(omega))


def test_a_homography_of_either_sign_is_a_rotation_but_a_folded_one_is_not():
    """A homography is known up to a scale of either sign: a rotation's stays one when
    negated. A mirror's, or any that takes the matched points behind the camera, does not."""
    K = camera().K
    H = geometry.rotation_homography(K, geometry.rotvec_to_matrix(np.radians([2.0, 5.0, -1.0])))
    u, v = np.meshgrid(np.linspace(0.0, 127.0, 9), np.linspace(0.0, 127.0, 9))
    points = np.stack([u.ravel(), v.ravel()], axis=1)
    assert is_rotation_homography(H, points) and is_rotation_homography(-H, points)
    mirror = K @ np.diag([-1.0, 1.0, 1.0]) @ np.linalg.inv(K)
    assert not is_rotation_homography(mirror, points) and not is_rotation_homography(-mirror, points)
    behind = geometry.rotation_homography(K, geometry.rotvec_to_matrix(np.radians([0.0, 80.0, 0.0])))
    assert not is_rotation_homography(behind, points)  # 80 degrees of yaw takes part of a 70 degree view behind
    assert not is_rotation_homography(np.zeros((3, 3)), points)
    assert not is_rotation_homography(np.full((3, 3), np.nan), points)


def test_homography_gives_nan_for_a_mirror_fit(scene, monkeypatch):
    """Matches fitted by a mirror homography (a mirrored view, or wrong matches) used to come
    out as the rotation nearest to it."""
    pair = scene.pair(np.radians([0, 3, 0]))
    K = pair.camera.K
    mirror = K @ np.diag([-1.0, 1.0, 1.0]) @ np.linalg.inv(K)
    monkeypatch.setattr(cv2, "findHomography", lambda p1, p2, *args: (mirror, np.ones((len(p1), 1), np.uint8)))
    assert np.all(np.isnan(HomographyEstimator().estimate_angular_velocity_batch([pair])))


def test_homography_needs_a_matching_camera(scene):
    pair = scene.pair(np.radians([0, 3, 0]))
    assert HomographyEstimator.needs == {"camera"}
    with pytest.raises(HmbenchError, match="camera intrinsics"):
        HomographyEstimator().estimate_batch([Pair(first=pair.first, second=pair.second, dt=DT_S)])
    wrong = Pair(first=pair.first, second=pair.second, dt=DT_S, camera=pair.camera.scaled(64, 64))
    with pytest.raises(HmbenchError, match="camera is 64x64"):
        HomographyEstimator().estimate_batch([wrong])


def test_homography_thresholds_are_options(scene):
    pair = scene.pair(np.radians([0, 3, 0]))
    strict = HomographyEstimator(min_inliers=10_000)
    assert np.isnan(strict.estimate(pair))
    assert strict.describe()["config"] == {"min_inliers": 10_000}  # a given option keys, a default does not
    assert HomographyEstimator().describe()["config"] == {}
    assert np.isfinite(HomographyEstimator().estimate(pair))
    assert HomographyEstimator().estimate_batch([]).shape == (0,)
    with pytest.raises(HmbenchError, match="min_matchs") as info:
        HomographyEstimator(min_matchs=5)
    assert "did you mean 'min_matches'" in info.value.hint


def test_names_match_the_plugin_registration():
    assert (ZeroEstimator.name, LinearRegressionEstimator.name, HomographyEstimator.name) == \
        ("zero", "linreg", "homography")
    assert LinearRegressionEstimator().trainable and not HomographyEstimator().trainable
    assert HomographyEstimator().gives_direction and not ZeroEstimator().gives_direction
