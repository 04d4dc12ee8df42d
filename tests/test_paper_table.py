"""The paper's Table 1 as the built-in estimators declare it: complete, transcribed right, one row each."""

import numpy as np

from hmbench import plugins
from hmbench.protocol import PAPER_BIN_COUNTS
from hmbench_estimators.paper_table1 import TABLE1


def test_every_row_of_table1_belongs_to_one_builtin_estimator_that_declares_it():
    registry = plugins.estimator_registry()
    assert sorted(p.table_row for p in TABLE1.values()) == list(range(1, 12))
    for name, paper in TABLE1.items():
        assert registry.get(name).load().paper is paper, name


def test_the_transcription_matches_the_reported_wme():
    for name, paper in TABLE1.items():
        assert len(paper.per_bin_deg) == len(PAPER_BIN_COUNTS) == 10, name
        assert abs(np.mean([m for m, _ in paper.per_bin_deg]) - paper.wme_deg) < 0.051, name


def test_estimators_of_no_paper_method_declare_none():
    registry = plugins.estimator_registry()
    assert registry.get("zero").load().paper is None and registry.get("kornia-rotation").load().paper is None


def test_a_run_records_the_paper_row_of_each_job_for_the_leaderboard(tmp_path):
    from hmbench.engine import runner
    from hmbench.protocol import Protocol
    from tests import fakes

    with fakes.registered("paper_table_fakes", ()):
        registry = plugins.estimator_registry()
        plan = runner.RunPlan(estimators=registry.select("zero,linreg"),
                              datasets=[(plugins.dataset_registry().get("tiny"), "20")],
                              protocol=Protocol(width=16, height=16), out_dir=tmp_path / "run")
        _, (zero, linreg) = runner.run(plan)
    assert zero.paper is None
    assert linreg.paper == TABLE1["linreg"].to_dict() and linreg.paper["method"] == "Linear Regression"
