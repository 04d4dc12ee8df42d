"""`hmbench compare`: --fail thresholds, cross-machine and cross-version warnings, refusals."""

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from hmbench import results
from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from hmbench.results import compare
from hmbench.results.compare import Threshold, parse_fail
from tests.run_fixtures import ENV, toy_truth_deg, write_run

TRUTH = toy_truth_deg()


def _run(tmp_path, name, offset_deg=0.5, pairs_per_s=500.0, env=None, **kw):
    """zero and ``good`` (truth + offset: WME equals the offset) at ``pairs_per_s``."""
    return results.load(write_run(tmp_path / name, {"zero": np.zeros_like(TRUTH), "good": TRUTH + offset_deg},
                                  truth_deg=TRUTH, speeds={"good": pairs_per_s}, env=env, **kw))


def test_parse_fail_specs():
    assert parse_fail(["wme:5%"]) == [Threshold("wme", 5.0, True)]
    assert parse_fail(["wme:0.5"]) == [Threshold("wme", 0.5, False)]
    assert parse_fail(["speed:10%, wme:.25", "SPEED:50"]) == [
        Threshold("speed", 10.0, True), Threshold("wme", 0.25, False), Threshold("speed", 50.0, False)]
    assert str(Threshold("wme", 5.0, True)) == "wme:5%" and str(Threshold("wme", 0.5, False)) == "wme:0.5"
    for bad in ("wme", "wme:", "wme:-1%", "mae:5%", "wme:5x", "5%"):
        with pytest.raises(HmbenchError, match="METRIC:VALUE"):
            parse_fail([bad])


@pytest.mark.parametrize("spec, base, new, regression", [
    ("wme:5%", 1.0, 1.06, True),      # +6% beyond 5%
    ("wme:5%", 1.0, 1.04, False),     # +4% within
    ("wme:5%", 2.0, 2.1, False),      # exactly +5% passes
    ("wme:5%", 1.0, 0.5, False),      # better
    ("wme:0.5", 3.0, 3.6, True),      # +0.6° beyond 0.5°
    ("wme:0.5", 3.0, 3.4, False),     # +0.4° within
    ("speed:10%", 500.0, 440.0, True),   # -12% beyond 10%
    ("speed:10%", 500.0, 460.0, False),  # -8% within
    ("speed:10%", 500.0, 900.0, False),  # faster
    ("speed:50", 500.0, 440.0, True),    # -60 pairs/s beyond 50
    ("wme:5%", math.nan, 1.0, False),    # unknown is not a regression
    ("wme:5%", 0.0, 0.1, True),          # from 0 any growth is beyond a relative threshold
])
def test_threshold_logic(spec, base, new, regression):
    (t,) = parse_fail([spec])
    assert t.exceeded(base, new) is regression


def test_compare_runs_flags_only_changes_beyond_the_threshold(tmp_path):
    base = _run(tmp_path, "base", offset_deg=1.0, pairs_per_s=500.0)
    within = _run(tmp_path, "within", offset_deg=1.04, pairs_per_s=460.0)
    worse = _run(tmp_path, "worse", offset_deg=1.2, pairs_per_s=300.0)
    thresholds = parse_fail(["wme:5%,speed:10%"])
    assert compare.compare_runs(base, within, thresholds).regressions == []
    (row,) = compare.compare_runs(base, worse, thresholds).regressions
    assert row.estimator == "good" and row.dataset == "toy"
    assert row.wme_change_deg == pytest.approx(0.2) and row.wme_change_pct == pytest.approx(20.0)
    assert row.speed_change_pct == pytest.approx(-40.0)
    assert row.regressions == ["WME up 20% (allowed 5%)", "speed down 40% (allowed 10%)"]
    absolute = compare.compare_runs(base, worse, parse_fail(["wme:0.25"]))
    assert absolute.regressions == []  # +0.2° is within 0.25°
    assert compare.compare_runs(base, worse).regressions == []  # no --fail, no verdict


def test_a_job_that_now_fails_is_a_regression_and_a_new_one_is_not(tmp_path):
    base = _run(tmp_path, "base")
    new = results.load(write_run(tmp_path / "new", {"zero": np.zeros_like(TRUTH)}, truth_deg=TRUTH,
                                 failed={"good": "RuntimeError: boom", "extra": "RuntimeError: x"}))
    comparison = compare.compare_runs(base, new, parse_fail(["wme:5%"]))
    assert [(r.estimator, r.regressions) for r in comparison.regressions] == [("good", ["was ok, now failed"])]
    extra = next(r for r in comparison.rows if r.estimator == "extra")
    assert extra.base_status is None and extra.new_status == "failed" and not extra.regressions


def test_same_machine_gives_no_warning(tmp_path):
    assert compare.compare_runs(_run(tmp_path, "a"), _run(tmp_path, "b")).warnings == []


def test_other_machine_or_library_versions_warn_that_timings_do_not_compare(tmp_path):
    base = _run(tmp_path, "a")
    other_machine = _run(tmp_path, "b", env={**ENV, "hostname": "box-b", "cpu_model": "Other CPU"})
    (warning,) = compare.compare_runs(base, other_machine).warnings
    assert "different machines" in warning and "'Test CPU' vs 'Other CPU'" in warning and "box-b" in warning
    assert "timings do not compare" in warning
    other_torch = _run(tmp_path, "c", env={**ENV, "versions": {**ENV["versions"], "torch": "2.14.0"}})
    (warning,) = compare.compare_runs(base, other_torch).warnings
    assert "library versions differ (torch 2.13.0 vs 2.14.0)" in warning
    new_hmbench = _run(tmp_path, "d", env={**ENV, "versions": {**ENV["versions"], "hmbench": "0.2.0"}})
    assert compare.compare_runs(base, new_hmbench).warnings == []  # the code under test may change


def test_refuses_runs_that_scored_different_pairs(tmp_path):
    base = _run(tmp_path, "a")
    with pytest.raises(HmbenchError, match="another protocol"):
        compare.compare_runs(base, _run(tmp_path, "b", protocol=Protocol(frame_step=3, bin_edges_deg=(0.0, 5.0, 10.0,
                                                                                                        15.0))))
    with pytest.raises(HmbenchError, match="fingerprint"):
        compare.compare_runs(base, _run(tmp_path, "c", dataset_meta={"fingerprint": "beefbeef", "dt_s": 1 / 6}))
    with pytest.raises(HmbenchError, match="--limit"):
        compare.compare_runs(base, _run(tmp_path, "d", limit=10))


def test_cli_exit_codes_table_and_warning(tmp_path):
    cli = CliRunner()
    base = _run(tmp_path, "base", offset_deg=1.0)
    worse = _run(tmp_path, "worse", offset_deg=1.2, env={**ENV, "hostname": "box-b"})
    result = cli.invoke(main_cmd(), ["compare", str(base.path), str(worse.path), "--fail", "wme:5%"])
    assert result.exit_code == 1
    assert "good" in result.stdout and "REGRESSION" in result.stdout and "+20.0" in result.stdout
    assert "warning: the runs come from different machines" in result.stderr
    assert "error: 1 regression(s) beyond --fail wme:5%: good on toy: WME up 20% (allowed 5%)" in result.stderr
    result = cli.invoke(main_cmd(), ["compare", str(base.path), str(worse.path), "--fail", "wme:25%"])
    assert result.exit_code == 0 and "no regression beyond wme:25%" in result.stderr
    result = cli.invoke(main_cmd(), ["compare", str(base.path), str(worse.path), "--fail", "wme:0.5", "--json"])
    doc = json.loads(result.stdout)
    assert result.exit_code == 0 and doc["thresholds"] == ["wme:0.5"]
    assert {r["estimator"]: r["wme_change_deg"] for r in doc["rows"]}["good"] == pytest.approx(0.2)
    result = cli.invoke(main_cmd(), ["compare", str(base.path), str(worse.path), "--fail", "wme=5"])
    assert result.exit_code == 2 and "is not METRIC:VALUE[%]" in result.output
    result = cli.invoke(main_cmd(), ["compare", str(base.path), str(tmp_path / "nowhere")])
    assert result.exit_code == 2 and "nowhere" in result.output and "Traceback" not in result.output


def main_cmd():
    from hmbench.cli import main

    return main
