"""Each metric against cases small enough to work out by hand."""

import json
import math
import time
import warnings

import numpy as np
import pytest

from hmbench.results.metrics import BinError, Scores, axis_errors, score

EDGES = (0.0, 5.0, 10.0, 15.0)


@pytest.fixture
def hand_case() -> Scores:
    # truth 1, 2 -> bin 0-5; 6 -> 5-10; 10-15 empty; 20 -> overflow (>= 15).
    # NaN is scored as 0, so the absolute errors are 1, 2, 6, 0.
    return score(np.array([1.0, 2.0, 6.0, 20.0]), np.array([2.0, 4.0, np.nan, 20.0]), EDGES, n_boot=200)


def test_per_bin_counts_means_and_population_std(hand_case):
    b0, b1, b2 = hand_case.per_bin
    assert (b0.lo_deg, b0.hi_deg, b0.count, b0.mae_deg, b0.std_deg) == (0.0, 5.0, 2, 1.5, 0.5)
    assert (b1.count, b1.mae_deg, b1.std_deg) == (1, 6.0, 0.0)
    assert b2.count == 0 and math.isnan(b2.mae_deg) and math.isnan(b2.std_deg)


def test_overflow_is_reported_but_not_in_wme(hand_case):
    assert hand_case.overflow == BinError(15.0, math.inf, 1, 0.0, 0.0)
    assert hand_case.wme_deg == pytest.approx((1.5 + 6.0) / 2)  # the empty bin and overflow are left out
    assert hand_case.nonempty_bins == 2


def test_overall_errors_coverage_and_pearson(hand_case):
    assert hand_case.n == 4
    assert hand_case.coverage == 0.75
    assert hand_case.mae_deg == pytest.approx((1 + 2 + 6 + 0) / 4)
    assert hand_case.rmse_deg == pytest.approx(math.sqrt((1 + 4 + 36 + 0) / 4))
    # truth deviations -6.25, -5.25, -1.25, 12.75; scored predictions 2, 4, 0, 20 deviate -4.5, -2.5, -6.5, 13.5
    assert hand_case.pearson_r == pytest.approx(221.5 / math.sqrt(230.75 * 251.0))


def test_infinite_predictions_are_scored_as_zero():
    s = score([3.0, 4.0], [np.inf, -np.inf], (0.0, 5.0), n_boot=0)
    assert s.coverage == 0.0
    assert s.per_bin[0].mae_deg == 3.5 and s.wme_deg == 3.5


def test_edges_belong_to_the_bin_above():
    s = score([0.0, 5.0, 10.0], [0.0, 0.0, 0.0], (0.0, 5.0, 10.0), n_boot=0)
    assert [b.count for b in s.per_bin] == [1, 1]
    assert s.overflow.count == 1  # exactly the last edge is overflow


def test_only_overflow_gives_nan_wme():
    s = score([60.0], [0.0], (0.0, 50.0))
    assert s.nonempty_bins == 0 and math.isnan(s.wme_deg)
    assert all(math.isnan(v) for v in s.wme_ci95_deg)


def test_constant_predictions_give_nan_r_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = score([1.0, 2.0, 7.0], [0.0, 0.0, 0.0], EDGES)
        single = score([1.0], [1.0], EDGES)
    assert math.isnan(s.pearson_r) and math.isnan(single.pearson_r)


@pytest.mark.parametrize("truth, pred, message", [
    ([-1.0, 2.0], [0.0, 0.0], "below the first bin edge"),
    ([np.nan, 2.0], [0.0, 0.0], "non-finite"),
    ([1.0, 2.0], [0.0], "one length"),
    ([], [], "no pairs"),
])
def test_bad_inputs_raise(truth, pred, message):
    with pytest.raises(ValueError, match=message):
        score(np.array(truth), np.array(pred), EDGES)


def test_bootstrap_is_stratified_by_bin():
    # Bin 0-5 always errs by 1; bin 5-10 holds errors 0 and 4, so a resample's bin mean is
    # 0, 2 or 4 (chance 1/4, 1/2, 1/4) and its WME 0.5, 1.5 or 2.5: the 2.5% and 97.5%
    # percentiles of 1000 resamples are the extremes.
    s = score([1.0, 2.0, 6.0, 8.0], [2.0, 3.0, 6.0, 4.0], (0.0, 5.0, 10.0), seed=3)
    assert s.wme_deg == 1.5
    assert s.wme_ci95_deg == (0.5, 2.5)


def test_bootstrap_is_deterministic_under_seed_and_contains_wme():
    rng = np.random.default_rng(0)
    truth = rng.uniform(0, 50, 300)
    pred = truth + rng.normal(0, 3, 300)
    a = score(truth, pred, range(0, 55, 5), seed=7)
    b = score(truth, pred, range(0, 55, 5), seed=7)
    c = score(truth, pred, range(0, 55, 5), seed=8)
    assert a.wme_ci95_deg == b.wme_ci95_deg
    assert a.wme_ci95_deg != c.wme_ci95_deg
    lo, hi = a.wme_ci95_deg
    assert lo < a.wme_deg < hi


def test_bootstrap_of_paper_sized_test_set_is_fast():
    rng = np.random.default_rng(1)
    truth = np.abs(rng.standard_t(2, 9000)) * 5
    pred = truth + rng.normal(0, 2, 9000)
    t0 = time.perf_counter()
    score(truth, pred, range(0, 55, 5), n_boot=1000)
    assert time.perf_counter() - t0 < 1.0


def test_to_dict_is_json_safe_and_round_trips(hand_case):
    d = hand_case.to_dict()
    text = json.dumps(d, allow_nan=False)  # raises on NaN or inf
    assert d["overflow"]["hi_deg"] is None
    assert d["per_bin"][2]["mae_deg"] is None
    back = Scores.from_dict(json.loads(text))
    assert back.overflow.hi_deg == math.inf
    assert back.wme_deg == hand_case.wme_deg and back.wme_ci95_deg == hand_case.wme_ci95_deg
    assert math.isnan(back.per_bin[2].std_deg)
    assert back.per_bin[:2] == hand_case.per_bin[:2]


def test_from_dict_ignores_extra_keys(hand_case):
    d = hand_case.to_dict() | {"axis": {"mae_x_deg": 1.0}}
    assert Scores.from_dict(d).n == 4


def test_axis_errors_by_hand():
    truth = np.array([[3.0, 0, 0], [0, 4.0, 0], [0, 0, 0.1], [1.0, 1.0, 0]])
    pred = np.array([[0, 3.0, 0], [0, 4.0, 0], [0, 0, 0.2], [np.nan, 0, 0]])
    out = axis_errors(truth, pred)
    # The NaN row counts as (0, 0, 0): |x| errors 3, 0, 0, 1; |y| 3, 0, 0, 1; |z| 0, 0, 0.1, 0.
    assert out["mae_x_deg"] == pytest.approx(1.0)
    assert out["mae_y_deg"] == pytest.approx(1.0)
    assert out["mae_z_deg"] == pytest.approx(0.025)
    # Direction: 90 deg and 0 deg; row 3 is below the 0.5 deg norm threshold, row 4 not finite.
    assert out["direction_error_deg"] == pytest.approx(45.0)
    assert out["direction_pairs"] == 2 and out["nonfinite_pairs"] == 1
    json.dumps(out, allow_nan=False)


def test_axis_errors_without_usable_direction():
    out = axis_errors(np.zeros((2, 3)), np.zeros((2, 3)))
    assert out["direction_error_deg"] is None and out["direction_pairs"] == 0


def test_axis_errors_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        axis_errors(np.zeros((2, 2)), np.zeros((2, 2)))
