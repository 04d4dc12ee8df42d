"""Paired comparisons: the WME difference of two estimators on the same pairs, its interval, and compare's test."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from hmbench import plugins, results
from hmbench.cli import main
from hmbench.engine import runner
from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from hmbench.results import compare, leaderboard, metrics, paired
from tests import fakes

EDGES = [0.0, 5.0, 10.0, 15.0, 20.0, 25.0]
#: Simulated datasets in the coverage test, and pairs per bin in each.
DATASETS, PER_BIN = 400, 40


def _truth(rng):
    """PER_BIN pairs in each of the five bins, uniform within it (degrees per Δt)."""
    return np.concatenate([rng.uniform(lo, hi, PER_BIN) for lo, hi in zip(EDGES[:-1], EDGES[1:])])


def _errors(rng, truth, shift=0.0):
    """Two estimators' absolute errors on the same pairs: a difficulty they share (it grows with the speed)
    plus each one's own noise, drawn from one distribution (and ``shift`` more for the second)."""
    shared = rng.gamma(2.0, 0.5 + truth / 10.0)
    a = shared + rng.exponential(1.0, truth.size)
    b = shared + rng.exponential(1.0, truth.size) + shift
    return np.stack([a, b])


def test_the_paired_interval_covers_a_zero_difference_95_percent_of_the_time():
    """Two estimators whose errors are drawn from one distribution: over many simulated datasets the 95%
    interval of their WME difference holds 0 in about 95% of them. The seeds are fixed, so the outcome is one
    number (0.950); the margin, four binomial standard errors of 400 datasets (±4.4 points), allows for the
    percentile bootstrap's small-sample bias. Broken intervals fall outside it: a 90% one covers 0.895 of
    these datasets, one of two unpaired bootstraps 1.000."""
    rng = np.random.default_rng(2029)
    covered = 0
    for k in range(DATASETS):
        truth = _truth(rng)
        (diff,) = paired.compare_all("sim", ["a", "b"], _errors(rng, truth), truth, EDGES, seed=k, n_boot=400)
        covered += diff.ci95_deg[0] <= 0.0 <= diff.ci95_deg[1]
    coverage = covered / DATASETS
    margin = 4 * np.sqrt(0.95 * 0.05 / DATASETS)
    assert 0.95 - margin <= coverage <= 0.95 + margin, coverage


def test_pairing_cancels_the_shared_difficulty_and_finds_a_real_difference():
    rng = np.random.default_rng(7)
    truth = _truth(rng)
    errors = _errors(rng, truth, shift=0.4)
    (diff,) = paired.compare_all("sim", ["a", "b"], errors, truth, EDGES, seed=0)
    assert diff.differs and diff.ci95_deg[0] > 0  # b is worse, and the interval says so
    # Unpaired, the two estimators' own intervals overlap: the shared difficulty hides the difference.
    (a_lo, a_hi), (b_lo, b_hi) = (metrics.score_errors(truth, e, EDGES, coverage=1.0, pearson=np.nan).wme_ci95_deg
                                  for e in errors)
    assert b_lo < a_hi
    paired_width = diff.ci95_deg[1] - diff.ci95_deg[0]
    assert paired_width < 0.5 * ((a_hi - a_lo) + (b_hi - b_lo))
    assert diff.swapped().ci95_deg == (-diff.ci95_deg[1], -diff.ci95_deg[0]) and not diff.swapped().ci95_deg[1] > 0


def test_one_row_resamples_exactly_what_the_scores_interval_resamples():
    rng = np.random.default_rng(3)
    truth = _truth(rng)
    errors = _errors(rng, truth)[0]
    index = metrics.bin_index(truth, EDGES)
    draws = metrics.bootstrap_wmes(errors[None, :], index, len(EDGES) - 1, seed=5, n_boot=300)
    scores = metrics.score_errors(truth, errors, EDGES, coverage=1.0, pearson=np.nan, seed=5, n_boot=300)
    assert tuple(np.percentile(draws[0], [2.5, 97.5])) == scores.wme_ci95_deg


# -- hmbench compare ----------------------------------------------------------------------------------

@pytest.fixture
def fake_plugin():
    with fakes.registered("paired_fakes", (fakes.SeededMean,)):
        yield


def _run(tmp_path, name, seed, dataset="tiny:80"):
    registry, datasets = plugins.estimator_registry(), plugins.dataset_registry()
    plan = runner.RunPlan(estimators=registry.select("seeded-mean,zero"),
                          datasets=[(datasets.get(n), a) for n, a in runner.parse_dataset_specs(dataset)],
                          protocol=Protocol(width=16, height=16), out_dir=tmp_path / name,
                          estimator_options={"*": {"seed": seed}})
    runner.run(plan)
    return results.load(tmp_path / name)


def test_compare_tests_each_jobs_change_pair_by_pair(tmp_path, fake_plugin):
    base, same, other = _run(tmp_path, "base", 0), _run(tmp_path, "same", 0), _run(tmp_path, "other", 3)
    rows = {r.estimator: r for r in compare.compare_runs(base, same).rows}
    assert rows["zero"].differs is False and rows["zero"].wme_change_ci95_deg == (0.0, 0.0)
    changed = {r.estimator: r for r in compare.compare_runs(base, other).rows}["seeded-mean"]
    lo, hi = changed.wme_change_ci95_deg
    assert lo <= changed.wme_change_deg <= hi
    assert changed.differs is True and (lo > 0 or hi < 0)  # another seed, another constant: a real change

    result = CliRunner().invoke(main, ["compare", str(base.path), str(other.path), "--json"])
    assert result.exit_code == 0, result.output
    import json

    record = {r["estimator"]: r for r in json.loads(result.stdout)["rows"]}["seeded-mean"]
    assert record["differs"] is True and record["wme_change_ci95_deg"] == [pytest.approx(lo), pytest.approx(hi)]
    table = CliRunner().invoke(main, ["compare", str(base.path), str(other.path)])
    assert "Δ WME 95% CI" in table.stdout and "differs" in table.stdout


def test_compare_refuses_a_paired_test_of_runs_scored_on_different_pairs(tmp_path, fake_plugin):
    base = _run(tmp_path, "base", 0)
    fewer = _run(tmp_path, "fewer", 0, dataset="tiny:60")
    fewer.meta["datasets"]["tiny:80"] = base.meta["datasets"]["tiny:80"]  # a dataset that hides its change
    fewer.predictions["dataset"] = "tiny:80"
    for job in fewer.meta["results"]:
        job["dataset"] = "tiny:80"
    fewer.results["dataset"] = "tiny:80"
    with pytest.raises(HmbenchError, match="scored on other pairs in .* the paired comparison needs the same pairs"):
        compare.compare_runs(base, fewer)


def test_report_paired_marks_a_one_seed_run_and_the_default_leaves_it_as_it_was(tmp_path, fake_plugin):
    run = _run(tmp_path, "base", 0)
    cli = CliRunner()
    plain = cli.invoke(main, ["report", str(run.path)])
    marked = cli.invoke(main, ["report", str(run.path), "--paired"])
    assert plain.exit_code == 0 and marked.exit_code == 0
    assert "vs next" not in plain.stdout and plain.stdout.rstrip() == leaderboard.markdown_report(run.meta).rstrip()
    header = next(line for line in marked.stdout.splitlines() if line.startswith("| Estimator |"))
    assert "| vs next |" in header and "`≠` where this row's WME differs" in marked.stdout
