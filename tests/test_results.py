"""run.json and predictions.csv: environment record, atomic writes, RunWriter, load and its errors."""

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import hmbench
from hmbench import results
from hmbench.engine import environment
from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from hmbench.results.metrics import score

PROTOCOL = Protocol(bin_edges_deg=(0.0, 5.0, 10.0))
ENV = {"versions": {"hmbench": hmbench.__version__}, "cpu_model": "test CPU"}


def predictions(estimator: str, truth_deg_s: list[float], pred_deg_s: list[float]) -> pd.DataFrame:
    return pd.DataFrame({"estimator": estimator, "dataset": "toy", "split": "test",
                         "pair_id": [f"p{i}" for i in range(len(truth_deg_s))], "dt_s": 0.5,
                         "truth_deg_s": truth_deg_s, "prediction_deg_s": pred_deg_s})


def ok_job(estimator: str, truth_deg_s: list[float], pred_deg_s: list[float]) -> results.JobResult:
    metrics = score(np.array(truth_deg_s) * 0.5, np.array(pred_deg_s) * 0.5, PROTOCOL.bin_edges_deg).to_dict()
    return results.JobResult(estimator, "toy", metrics=metrics,
                             timing={"setup_s": 0.1, "fit_s": 0.0, "ms_per_pair_wall": 2.0, "ms_per_pair_cpu": 1.5,
                                     "pairs_per_s": 500.0, "torch_threads": 2, "opencv_threads": 2, "batches": 1})


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    out = tmp_path / "run"
    writer = results.RunWriter(out, {"command": ["hmbench", "run"], "seed": 0, "protocol": PROTOCOL,
                                     "environment": ENV, "datasets": {"toy": {"fingerprint": "f00d"}}})
    # truth in deg/s at dt 0.5 s: 2, 12, 30 deg/s -> 1, 6, 15 deg per Δt.
    truth, zeros = [2.0, 12.0, 30.0], [0.0, 0.0, 0.0]
    writer.add_result(ok_job("zero", truth, zeros), predictions("zero", truth, zeros))
    writer.add_result(results.JobResult("broken", "toy", "failed", "RuntimeError: boom"), None)
    writer.finish("failed")
    return out


def test_environment_records_versions_machine_and_git():
    env = environment.environment(cwd=Path(hmbench.__file__).parent)
    assert set(env["versions"]) == {"hmbench", "python", "torch", "kornia", "opencv", "numpy", "pandas"}
    assert env["versions"]["numpy"] == np.__version__
    assert env["logical_cpus"] >= 1 and env["hostname"]
    assert {"platform", "cpu_model", "torch_threads", "opencv_threads"} <= set(env)
    inside_git = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(hmbench.__file__).parent,
                                capture_output=True).returncode == 0
    if inside_git:
        assert len(env["git_commit"]) == 40 and isinstance(env["git_dirty"], bool)
    json.dumps(env, allow_nan=False)


def test_environment_outside_git_does_not_fail(tmp_path):
    env = environment.environment(cwd=tmp_path)
    assert env["git_commit"] is None and env["git_dirty"] is None


def test_atomic_write_json_turns_nan_into_null_and_leaves_no_temp_files(tmp_path):
    path = tmp_path / "x.json"
    results.atomic_write_json(path, {"a": math.nan, "b": [np.float64(1.5), np.inf], "c": (np.int64(2), Path("p"))})
    assert json.loads(path.read_text()) == {"a": None, "b": [1.5, None], "c": [2, "p"]}
    results.atomic_write_text(path, "second")
    assert path.read_text() == "second"
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_run_json_is_rewritten_after_every_job(tmp_path):
    out = tmp_path / "deep" / "run"
    writer = results.RunWriter(out, {"seed": 1, "protocol": PROTOCOL.to_dict(), "environment": ENV})
    doc = json.loads((out / "run.json").read_text())
    assert doc["status"] == "running" and doc["results"] == [] and doc["finished"] is None
    assert list(pd.read_csv(out / "predictions.csv").columns) == list(results.CSV_COLUMNS)

    writer.add_result(ok_job("zero", [2.0], [0.0]), predictions("zero", [2.0], [0.0]))
    writer.meta["datasets"]["toy"] = {"fingerprint": "f00d"}
    extra = predictions("other", [2.0], [math.nan]).assign(pred_wx_rad_s=0.1)
    writer.add_result(ok_job("other", [2.0], [math.nan]), extra)
    doc = json.loads((out / "run.json").read_text())
    assert doc["status"] == "running"
    assert [r["estimator"] for r in doc["results"]] == ["zero", "other"]
    assert doc["datasets"] == {"toy": {"fingerprint": "f00d"}}
    table = pd.read_csv(out / "predictions.csv")
    assert list(table["estimator"]) == ["zero", "other"]
    assert list(table.columns) == list(results.CSV_COLUMNS)
    assert table["pred_wx_rad_s"].isna().tolist() == [True, False]  # empty for an estimator without direction
    assert math.isnan(table["prediction_deg_s"][1])

    writer.finish("complete")
    doc = json.loads((out / "run.json").read_text())
    assert doc["status"] == "complete" and doc["finished"] >= doc["created"]
    assert doc["schema_version"] == 1 and doc["hmbench_version"] == hmbench.__version__  # no seeds: as before them
    assert writer.run_meta == doc


def test_writer_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="protocol"):
        results.RunWriter(tmp_path, {})
    with pytest.raises(ValueError, match="status"):
        results.RunWriter(tmp_path, {"protocol": PROTOCOL, "status": "ok"})
    writer = results.RunWriter(tmp_path, {"protocol": PROTOCOL})
    with pytest.raises(ValueError, match="pair_id"):
        writer.add_result(ok_job("zero", [2.0], [0.0]), predictions("zero", [2.0], [0.0]).drop(columns="pair_id"))
    with pytest.raises(ValueError, match="status must be"):
        writer.finish("done")


def test_load_round_trip(run_dir):
    run = results.load(run_dir)
    assert run.path == run_dir and run.meta["status"] == "failed"
    assert run.protocol == PROTOCOL
    zero, broken = run.results.to_dict("records")
    assert (zero["estimator"], zero["status"], zero["n"]) == ("zero", "ok", 3)
    assert zero["wme_deg"] == pytest.approx((1.0 + 6.0) / 2)  # 15 deg per Δt is overflow
    assert zero["coverage"] == 1.0 and zero["ms_per_pair"] == 2.0 and zero["pairs_per_s"] == 500.0
    assert math.isnan(zero["pearson_r"])
    assert (broken["status"], broken["error"]) == ("failed", "RuntimeError: boom")
    assert math.isnan(broken["wme_deg"])

    assert list(run.per_bin["mae_deg"]) == [1.0, 6.0, 15.0]
    assert list(run.per_bin["overflow"]) == [False, False, True]
    assert run.per_bin["hi_deg"].iloc[-1] == math.inf
    assert list(run.predictions["pair_id"]) == ["p0", "p1", "p2"]


def _edit_json(path: Path, change) -> None:
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))


def _newer_schema(doc):
    doc["schema_version"] = results.SCHEMA_VERSION + 1


def _no_protocol(doc):
    del doc["protocol"]


def _job_without_status(doc):
    del doc["results"][0]["status"]


def _ok_without_metrics(doc):
    del doc["results"][0]["metrics"]


def _legacy(doc):
    """run.json as an hmbench before predictions_bytes wrote it."""
    del doc["predictions_bytes"], doc["predictions_parts"]


@pytest.mark.parametrize("damage, file_name, words", [
    pytest.param(lambda d: (d / "run.json").unlink(), "run.json", "missing", id="no-run-json"),
    pytest.param(lambda d: (d / "run.json").write_text((d / "run.json").read_text()[:200]), "run.json",
                 "not valid JSON", id="truncated-json"),
    pytest.param(lambda d: _edit_json(d / "run.json", _newer_schema), "run.json", "schema version", id="newer-schema"),
    pytest.param(lambda d: _edit_json(d / "run.json", _no_protocol), "run.json", "protocol", id="no-protocol"),
    pytest.param(lambda d: _edit_json(d / "run.json", _job_without_status), "run.json", r"results\[0\]",
                 id="job-without-status"),
    pytest.param(lambda d: _edit_json(d / "run.json", _ok_without_metrics), "run.json", "no metrics",
                 id="ok-without-metrics"),
    pytest.param(lambda d: (d / "predictions.csv").unlink(), "predictions.csv", "missing", id="no-predictions"),
    pytest.param(lambda d: (d / "predictions.csv").write_text(""), "predictions.csv", "cut short",
                 id="empty-predictions"),
    pytest.param(lambda d: (_edit_json(d / "run.json", _legacy), (d / "predictions.csv").write_text("")),
                 "predictions.csv", "not a readable CSV", id="empty-predictions-of-an-old-run"),
    pytest.param(lambda d: (_edit_json(d / "run.json", _legacy), pd.read_csv(d / "predictions.csv")
                            .drop(columns="truth_deg_s").to_csv(d / "predictions.csv")),
                 "predictions.csv", "truth_deg_s", id="missing-column"),
])
def test_load_errors_name_the_file(run_dir, damage, file_name, words):
    damage(run_dir)
    with pytest.raises(HmbenchError, match=words) as info:
        results.load(run_dir)
    assert file_name in str(info.value)
    assert info.value.hint


def test_newer_schema_says_upgrade(run_dir):
    _edit_json(run_dir / "run.json", _newer_schema)
    with pytest.raises(HmbenchError) as info:
        results.load(run_dir)
    assert info.value.hint == "upgrade hmbench"


def test_load_missing_directory(tmp_path):
    with pytest.raises(HmbenchError, match="does not exist") as info:
        results.load(tmp_path / "nope")
    assert "nope" in str(info.value)


def test_atomic_writes_respect_the_umask(tmp_path):
    import os

    from hmbench.results import atomic_write_text

    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "x.md", "hello")
    finally:
        os.umask(old)
    assert (tmp_path / "x.md").stat().st_mode & 0o777 == 0o644


def test_a_job_result_round_trips_through_run_json_and_a_bad_one_names_its_place():
    job = ok_job("zero", [2.0], [0.0])
    job.raised_pairs = {"count": 1, "first_error": "E: x", "first_pair_id": "p0"}
    doc = job.to_json()
    assert doc["wme_deg"] == job.wme_deg and doc["per_bin"] == job.metrics["per_bin"]  # the headline stays on top
    assert "traceback" not in doc  # unset fields are left out
    assert results.JobResult.from_json({**doc, "from_a_newer_hmbench": 1}) == job
    with pytest.raises(HmbenchError, match=r"results\[3\] is malformed.*status"):
        results.JobResult.from_json({"estimator": "x", "dataset": "d", "status": "done"}, "results[3]")
    with pytest.raises(HmbenchError, match=r"results\[4\] lacks"):
        results.JobResult.from_json({"estimator": "x"}, "results[4]")


def test_a_jobs_status_changes_only_through_end():
    job = results.JobResult("zero", "synthetic")
    with pytest.raises(AttributeError, match="JobResult.end"):
        job.status = "failed"  # type: ignore[misc]
    assert job.end("failed", "broke", retryable=True) is job
    assert (job.status, job.error, job.retryable) == ("failed", "broke", True)
    with pytest.raises(ValueError, match="job status must be one of"):
        job.end("exploded", "?")  # type: ignore[arg-type]
