"""The shared dense-flow module: known shifts, rotation flow, batches, the magnitude mode."""

import cv2
import numpy as np
import pytest

from hmbench import flow, geometry
from tests.helpers_images import RotatingScene, shifted_pair


@pytest.mark.parametrize("method", flow.METHODS)
def test_dense_flow_recovers_a_known_shift(method):
    pair = shifted_pair((3, -2))
    f = flow.dense_flow(pair.first, pair.second, method)
    assert f.shape == (128, 128, 2) and f.dtype == np.float32
    median = np.median(f[16:-16, 16:-16].reshape(-1, 2), axis=0)
    tol = 0.1 if method == "dis" else 0.3
    np.testing.assert_allclose(median, [3.0, -2.0], atol=tol)


def test_grey_converts_rgb_and_passes_grey_frames_through():
    rgb = shifted_pair((0, 0)).first
    g = flow.grey(rgb)
    assert g.shape == rgb.shape[:2] and g.dtype == np.uint8
    np.testing.assert_array_equal(g, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    assert flow.grey(g) is g


def test_dense_flow_accepts_grey_frames():
    pair = shifted_pair((2, 1))
    grey = flow.dense_flow(pair.first[..., 1], pair.second[..., 1])
    assert grey.shape == (128, 128, 2)
    np.testing.assert_allclose(np.median(grey[16:-16, 16:-16].reshape(-1, 2), axis=0), [2.0, 1.0], atol=0.1)


def test_dis_matches_rotation_flow():
    pair = RotatingScene(seed=1).pair(np.radians([1.0, 3.0, 0.5]))
    truth = geometry.rotation_flow(pair.camera.K, geometry.rotvec_to_matrix(pair.angular_velocity * pair.dt), 128, 128)
    f = flow.dense_flow(pair.first, pair.second, "dis")
    epe = np.hypot(*(f - truth).transpose(2, 0, 1))
    assert np.median(epe) < 0.3


def test_unknown_method():
    pair = shifted_pair((0, 0))
    with pytest.raises(ValueError, match="farneback"):
        flow.dense_flow(pair.first, pair.second, "raft")
    with pytest.raises(ValueError, match="unknown flow method"):
        flow.dense_flow_batch([pair.first], [pair.second], "raft")


def test_batch_equals_single_and_is_deterministic_across_threads():
    pairs = [shifted_pair((s, -s), seed=s) for s in range(5)]
    firsts, seconds = [p.first for p in pairs], [p.second for p in pairs]
    single = np.stack([flow.dense_flow(a, b) for a, b in zip(firsts, seconds)])
    for workers in (1, 2, 3):
        batch = flow.dense_flow_batch(firsts, seconds, workers=workers)
        assert batch.shape == (5, 128, 128, 2) and batch.dtype == np.float32
        np.testing.assert_array_equal(batch, single)
    np.testing.assert_array_equal(flow.dense_flow_batch(firsts, seconds), single)


def test_batch_rejects_mismatched_or_empty_input():
    pair = shifted_pair((1, 1))
    with pytest.raises(ValueError, match="second frames"):
        flow.dense_flow_batch([pair.first, pair.first], [pair.second])
    with pytest.raises(ValueError, match="at least one"):
        flow.dense_flow_batch([], [])


def test_mode_of_rounded_magnitudes():
    f = np.zeros((10, 10, 2), np.float32)
    f[:6] = [2.4, 0.0]    # 60 vectors of length 2.4 -> 2
    f[6:] = [3.0, 4.0]    # 40 vectors of length 5
    assert flow.flow_magnitude_mode(f) == 2
    f[:6] = [1.0, 1.0]    # length 1.41 -> 1
    f[6:8] = [0.0, -1.6]  # length 1.6 -> 2
    assert flow.flow_magnitude_mode(f) == 1
    assert isinstance(flow.flow_magnitude_mode(f), int)


def test_mode_ties_and_non_finite_vectors():
    f = np.zeros((2, 2, 2), np.float32)
    f[0] = [7.0, 0.0]
    f[1] = [0.0, 3.0]
    assert flow.flow_magnitude_mode(f) == 3  # tie: the smaller magnitude
    f[1, 0] = np.nan
    f[1, 1] = np.inf
    assert flow.flow_magnitude_mode(f) == 0  # two non-finite vectors vote 0, beating one 7


def test_modes_batch():
    flows = np.zeros((3, 8, 8, 2), np.float32)
    flows[1, ..., 0] = 4.2
    flows[2, ..., 1] = -9.7
    np.testing.assert_array_equal(flow.flow_magnitude_modes(flows), [0, 4, 10])
    with pytest.raises(ValueError, match="shape"):
        flow.flow_magnitude_modes(flows[0])


def test_mode_of_a_shifted_pair():
    for s in range(0, 8, 2):
        pair = shifted_pair((s, 0), seed=s)
        assert flow.flow_magnitude_mode(flow.dense_flow(pair.first, pair.second)) == s


def test_flow_does_not_depend_on_the_size_of_an_earlier_call():
    from tests.helpers_images import textured_image

    big = textured_image(128, 128, seed=3)
    shifted = np.roll(big, 3, axis=1)
    before = flow.dense_flow(big, shifted)
    flow.dense_flow(big[:32, :32], shifted[:32, :32])
    np.testing.assert_array_equal(flow.dense_flow(big, shifted), before)
