"""The synthetic ground truth is exact and the speeds are distributed like the paper's.

- the exact flow warps the second frame back onto the first, outside hands and occlusions;
- the paper's homography baseline recovers the speed on the textured preset;
- the default test split's speeds, in 5° per Δt bins, are skewed like Table 1.
"""

import cv2
import numpy as np
import pytest

from hmbench.protocol import PAPER
from hmbench_datasets.synthetic.dataset import SyntheticDataset
from hmbench_estimators.homography import HomographyEstimator

DEG_PER_DT = PAPER.frame_step / 30.0  # deg/s -> degrees per Δt


def _picks(ds, targets_deg_per_dt, n_max):
    speeds = ds.truths("test", PAPER)[:n_max] * DEG_PER_DT
    return [int(np.argmin(np.abs(speeds - t))) for t in targets_deg_per_dt]


def _warp_back(pair, flow):
    h, w = flow.shape[:2]
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(pair.second, u + flow[..., 0], v + flow[..., 1], cv2.INTER_CUBIC)


def _checkable(pair):
    """Pixels away from hands, occlusions and surface edges (where pixels mix two motions)."""
    flow = pair.truth_extra["flow"]
    # A surface edge is a jump in the flow; a smooth (rotation) flow has small second differences.
    jump = np.abs(cv2.Laplacian(flow, cv2.CV_32F)).sum(-1) > 0.2
    bad = pair.truth_extra["hand_mask"] | pair.truth_extra["occlusion_mask"] | jump
    return ~cv2.dilate(bad.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)


def _photometric_error(pair, shift_px=0.0):
    flow = pair.truth_extra["flow"] + np.float32(shift_px)
    diff = np.abs(_warp_back(pair, flow).astype(np.float32) - pair.first.astype(np.float32)).mean(-1)
    return float(diff[_checkable(pair)].mean())


@pytest.fixture(scope="module")
def lab_pairs():
    ds = SyntheticDataset("lab:effects=0:test_pairs=1500")
    return [ds.pair("test", PAPER, i) for i in _picks(ds, [0.5, 3.0, 8.0, 15.0, 25.0, 35.0], 1500)]


@pytest.fixture(scope="module")
def textured_pairs():
    ds = SyntheticDataset("textured:effects=0:test_pairs=1500")
    return [ds.pair("test", PAPER, i) for i in _picks(ds, [0.5, 4.0, 12.0, 25.0], 1500)]


def test_flow_warps_the_second_frame_back_onto_the_first(lab_pairs):
    for pair in lab_pairs:
        assert _checkable(pair).mean() > 0.2
        assert _photometric_error(pair) < 2.5, pair.pair_id


def test_the_exact_flow_beats_a_slightly_wrong_one(textured_pairs):
    """On rich texture a quarter-pixel error in the flow is clearly worse than the truth."""
    for pair in textured_pairs:
        exact = _photometric_error(pair)
        assert exact < 6.0
        assert exact < 0.8 * _photometric_error(pair, 0.25)
        assert exact < 0.8 * _photometric_error(pair, -0.25)


def test_hands_have_their_own_flow():
    """Where a hand is in both frames, its own flow carries it from one frame to the other."""
    ds = SyntheticDataset("lab:effects=0:test_pairs=3000")
    visible = ds.sequences("test")[0].hand_tracks.visible.any(axis=1)
    candidates = np.flatnonzero(visible[:-5] & visible[5:])[::40][:8]
    checked = 0
    for index in candidates:
        pair = ds.pair("test", PAPER, int(index))
        error = hand_warp_error(pair, min_px=200)
        if error is None:
            continue
        assert error < 4.0, pair.pair_id
        checked += 1
    assert checked >= 3


def hand_warp_error(pair, min_px, shift_px=0.0):
    """Mean absolute grey-level error, over the hand pixels visible in both frames (eroded by
    one pixel), of the second frame warped back by the exact flow (plus ``shift_px`` on both
    axes); None under ``min_px`` of them."""
    hand = pair.truth_extra["hand_mask"] & ~pair.truth_extra["occlusion_mask"]
    hand = cv2.erode(hand.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    if hand.sum() < min_px:
        return None
    back = _warp_back(pair, pair.truth_extra["flow"] + np.float32(shift_px)).astype(np.float32)
    return float(np.abs(back - pair.first.astype(np.float32)).mean(-1)[hand].mean())


def test_homography_recovers_the_speed_on_the_textured_preset():
    ds = SyntheticDataset("textured:hands=0:effects=0:test_pairs=3000")
    picks = _picks(ds, np.linspace(0.5, 20.0, 16), 3000)
    estimator = HomographyEstimator()
    errors = []
    for index in picks:
        pair = ds.pair("test", PAPER, index, with_flow=False)
        estimate = estimator.estimate(pair.blind())
        errors.append(abs(estimate - pair.truth) * DEG_PER_DT)
    errors = np.array(errors)
    assert np.isfinite(errors).all()
    assert np.median(errors) < 0.5 and np.mean(errors < 0.5) >= 0.75, errors.round(2)


def test_default_test_split_is_skewed_like_table_1():
    speeds = SyntheticDataset().truths("test", PAPER) * DEG_PER_DT
    counts, _ = np.histogram(speeds, bins=np.arange(0.0, 55.0, 5.0))
    assert len(speeds) == 8797
    assert counts.min() >= 15, counts                   # every bin up to 45-50 holds pairs
    assert 0.70 < counts[0] / len(speeds) < 0.90, counts  # most pairs in 0-5 (the paper: 83%)
    assert counts[0] > 5 * counts[1] > 5 * counts[2]     # a thin tail
    assert counts[1] > counts[3] > counts[9]
    assert np.mean(speeds >= 50.0) < 0.02
    assert 250.0 < speeds.max() / DEG_PER_DT < 800.0      # head turns peak at a few hundred deg/s
