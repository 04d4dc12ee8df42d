"""A one-seed run reads exactly as it did before ``--seeds``: every rendering of its leaderboards, byte for byte.

``tests/golden/one_seed`` holds a one-seed run.json and its renderings as main ce7256c wrote
them (``tests/golden/make_one_seed.py``): Markdown report with the paper's table, plain text,
JSON, CSV and the fitted terminal table at two widths. The committed board of ``make run`` is
such a run, so regenerating it with one seed must not change it.
"""

from __future__ import annotations

import json

import pytest

from tests.golden.make_one_seed import HERE, render

GOLDEN = json.loads((HERE / "run.json").read_text(encoding="utf-8"))
RENDERED = render(GOLDEN)


@pytest.mark.parametrize("name", sorted(RENDERED))
def test_a_one_seed_runs_renderings_are_byte_identical_to_mains(name):
    assert RENDERED[name] == (HERE / name).read_text(encoding="utf-8")


def test_the_golden_run_is_a_one_seed_run_with_a_board_worth_comparing():
    jobs = GOLDEN["results"]
    assert "seeds" not in GOLDEN and not any("seed" in job or "ensemble" in job for job in jobs)
    statuses = {job["status"] for job in jobs}
    assert {"ok", "failed"} <= statuses and any(job.get("raised_pairs") for job in jobs)
    assert any(job.get("fit") or (job.get("timing") or {}).get("fit_cache") for job in jobs)  # learned ones trained


def test_a_fresh_one_seed_run_records_what_main_recorded(tmp_path):
    """The same one-seed run today (the jobs whose numbers do not go through BLAS or OpenCV): the same
    job records with the same scores, and run.json gains only its paired ``comparisons``."""
    from hmbench import plugins
    from hmbench.engine import runner
    from hmbench.protocol import Protocol
    from tests import fakes

    names, dataset = "zero,counting-mean,raises-on-some,abstains,broken", "every-bin:110"
    with fakes.registered("golden_again", estimators=(fakes.CountingMean, fakes.RaisesOnSome, fakes.Abstains,
                                                      fakes.Broken), datasets=(fakes.EveryBinDataset,)):
        registry, datasets = plugins.estimator_registry(), plugins.dataset_registry()
        plan = runner.RunPlan(estimators=registry.select(names), datasets=[(datasets.get("every-bin"), "110")],
                              protocol=Protocol(), out_dir=tmp_path / "run", threads=1,
                              estimator_options={"*": {"seed": 0, "profile": "tiny"}})
        runner.run(plan)
    fresh = json.loads((tmp_path / "run" / "run.json").read_text(encoding="utf-8"))
    assert set(fresh) == set(GOLDEN) | {"comparisons"}
    golden_jobs = {job["estimator"]: job for job in GOLDEN["results"] if job["dataset"] == dataset}
    for job in fresh["results"]:
        before = golden_jobs[job["estimator"]]
        # retryable: whether a resume may help a failed job, recorded since the golden run (issue #27)
        assert set(job) - {"plugin_version", "retryable"} == set(before) - {"plugin_version"}, job["estimator"]
        assert job.get("metrics") == before.get("metrics") and job["status"] == before["status"]
    assert {c["a"] for c in fresh["comparisons"]} | {c["b"] for c in fresh["comparisons"]} == \
        {"zero", "counting-mean", "raises-on-some", "abstains"}
