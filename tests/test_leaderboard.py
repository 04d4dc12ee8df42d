"""Leaderboards from a small run written by RunWriter and read back with results.load."""

import io
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from rich.console import Console

from hmbench import results
from hmbench.protocol import Protocol
from hmbench.results import board, leaderboard, terminal
from hmbench.results.metrics import score

PROTOCOL = Protocol(bin_edges_deg=(0.0, 5.0, 10.0, 15.0))
DT_S = 1 / 6
# Degrees per Δt: bins 0-5 hold 1 and 3, 5-10 holds 7, 10-15 is empty, 20 is overflow (>= 15).
TRUTH_DEG = np.array([1.0, 3.0, 7.0, 20.0])
TIMING = {"setup_s": 0.1, "fit_s": 0.0, "ms_per_pair_wall": 0.5, "ms_per_pair_cpu": 0.4, "pairs_per_s": 2000.0,
          "torch_threads": 2, "opencv_threads": 2, "batches": 1}


def _ok(estimator: str, pred_deg: np.ndarray, info: dict) -> tuple[results.JobResult, pd.DataFrame]:
    metrics = score(TRUTH_DEG, pred_deg, PROTOCOL.bin_edges_deg, seed=0).to_dict()
    job = results.JobResult(estimator, "toy", estimator_info=info, metrics=metrics, timing=TIMING)
    frame = pd.DataFrame({"estimator": estimator, "dataset": "toy", "split": "test",
                          "pair_id": [f"p{i}" for i in range(4)], "dt_s": DT_S,
                          "truth_deg_s": TRUTH_DEG / DT_S, "prediction_deg_s": pred_deg / DT_S})
    return job, frame


@pytest.fixture
def run_meta(tmp_path: Path) -> dict:
    writer = results.RunWriter(tmp_path / "run", {
        "command": ["hmbench", "run", "--datasets", "toy"], "seed": 0, "protocol": PROTOCOL,
        "environment": {"versions": {"hmbench": "0.1.0", "torch": "2.13.0"}, "cpu_model": "Test CPU",
                        "logical_cpus": 2, "torch_threads": 2, "opencv_threads": 2, "git_commit": "abc123",
                        "git_dirty": True},
        "datasets": {"toy": {"fingerprint": "f00dfeed", "version": "1", "dt_s": DT_S}},
    })
    # zero: errors 1, 3 | 7 | - | 20 -> 2.0 ± 1.0, 7.0 ± 0.0, WME 4.5.
    writer.add_result(*_ok("zero", np.zeros(4), {"name": "zero", "version": "1", "config": {}}))
    # good: errors 0.5, 1.5 | 2 | - | 20 (NaN scored as 0) -> 1.0 ± 0.5, 2.0 ± 0.0, WME 1.5, coverage 75%.
    good_info = {"name": "good", "version": "2", "config": {"k": 1}, "training": {"profile": "cpu", "epochs": 3}}
    writer.add_result(*_ok("good", np.array([1.5, 1.5, 9.0, np.nan]), good_info))
    writer.add_result(results.JobResult("broken", "toy", "failed", "RuntimeError: boom\nTraceback line"), None)
    writer.add_result(results.JobResult("geo", "toy", "skipped", "needs camera, which toy does not provide"), None)
    writer.finish("failed")
    return results.load(tmp_path / "run").meta


def _table_lines(markdown: str) -> list[str]:
    return [line for line in markdown.splitlines() if line.startswith("|")]


def test_markdown_table_layout_and_values(run_meta):
    text = leaderboard.markdown_table(run_meta, "toy")
    header, align, first, second = _table_lines(text)
    assert header == ("| Estimator | 0-5 (2) | 5-10 (1) | 10-15 (0) | >=15 (1) † | WME [95% CI] | MAE | Bins used "
                      "| Input frames | Coverage (%) | ms/pair | pairs/s |")
    assert align == "|:---|" + "---:|" * 11
    # Sorted by WME: good (1.5) before zero (4.5). Bootstrap: good's 0-5 mean is 0.5, 1 or
    # 1.5 and 5-10 fixed at 2, so its WME ranges over 1.25..1.75; zero's over 4..5.
    assert first == "| good | 1.0 ± 0.5 | 2.0 ± 0.0 | – | 20.0 ± 0.0 | 1.5 [1.2, 1.8] | 6.00 | 2/3 | 2 | 75.0 | 0.5 | 2000 |"
    assert second == "| zero | 2.0 ± 1.0 | 7.0 ± 0.0 | – | 20.0 ± 0.0 | 4.5 [4.0, 5.0] | 7.75 | 2/3 | 2 | 100.0 | 0.5 | 2000 |"
    assert "degrees per Δt = 5 frames (0.167 s)" in text
    assert "† >=15: pairs at or above 15° per Δt; reported, not in the WME." in text


def test_unfinished_jobs_are_listed_with_their_reason(run_meta):
    text = leaderboard.markdown_table(run_meta, "toy")
    assert "- `broken`: failed — RuntimeError: boom\n" in text
    assert "- `geo`: skipped — needs camera, which toy does not provide" in text
    assert "broken |" not in text and "Traceback" not in text


def test_dataset_without_finished_jobs(run_meta):
    for job in run_meta["results"]:
        job["status"], job["error"] = "interrupted", "interrupted by the user"
    text = leaderboard.markdown_table(run_meta, "toy")
    assert not _table_lines(text)
    assert "No estimator finished" in text and "`good`: interrupted — interrupted by the user" in text


def test_markdown_report_header_and_tables(run_meta):
    text = leaderboard.markdown_report(run_meta)
    assert text.startswith("# hmbench leaderboard\n")
    assert "> Run status: **failed**" in text
    assert "## toy (fingerprint `f00dfeed`)" in text
    assert "Command: `hmbench run --datasets toy`" in text
    assert "Seed: 0" in text
    assert "Δt = 5 frames, frames resized to 128×128" in text and "10-15 and >=15 (overflow, not in the WME)" in text
    assert "hmbench 0.1.0, torch 2.13.0" in text
    assert "Git commit: `abc123` (with uncommitted changes)" in text
    assert "CPU: Test CPU, 2 logical CPUs; torch threads 2, OpenCV threads 2" in text
    assert 'Estimator `good`: version 2, config `{"k": 1}`, training `{"epochs": 3, "profile": "cpu"}`' in text
    assert "| good | 1.0 ± 0.5 |" in text


def test_report_of_a_complete_run_has_no_status_warning(run_meta):
    run_meta["status"] = "complete"
    assert "Run status" not in leaderboard.markdown_report(run_meta)


def _terminal(run_meta: dict, width: int) -> str:
    """The toy board as the terminal shows it at ``width`` columns."""
    console = Console(record=True, width=width, file=io.StringIO())
    console.print(terminal.fitted(board.build([(None, run_meta)], "toy"), width))
    return console.export_text()


def test_terminal_table_has_the_same_columns_and_cells(run_meta):
    rendered = _terminal(run_meta, 250)
    header = next(line for line in rendered.splitlines() if line.startswith("Estimator"))
    assert re.split(r"\s{2,}", header)[:5] == ["Estimator", "0-5 (2)", "5-10 (1)", "10-15 (0)", ">=15 (1) †"]
    assert "1.0 ± 0.5" in rendered and "1.5 [1.2, 1.8]" in rendered
    assert rendered.index("good") < rendered.index("zero")
    assert "not ranked: broken: failed — RuntimeError: boom" in rendered


def test_datasets_that_failed_to_open_are_reported(run_meta):
    run_meta["results"].append({"estimator": "zero", "dataset": "missing", "status": "failed",
                                "error": "dataset: ModuleNotFoundError: x"})
    assert leaderboard.dataset_labels(run_meta) == ["toy", "missing"]
    assert "## missing\n" in leaderboard.markdown_report(run_meta)


def _tasks(workers: int, estimate_wall_s: float, reused: int = 0) -> dict:
    return {"count": 4, "shard_size": 1, "retried": 0, "workers": workers, "reused": reused,
            "estimate_wall_s": estimate_wall_s}


def test_serial_runs_have_no_wall_throughput_column(run_meta):
    for job in run_meta["results"]:
        job["tasks"] = _tasks(1, 0.01)
    text = leaderboard.markdown_table(run_meta, "toy")
    assert "wall pairs/s" not in text
    assert _table_lines(text)[0].endswith("| ms/pair | pairs/s |")


def test_jobs_on_several_workers_show_the_wall_throughput_of_their_parallel_step(run_meta):
    # The toy split has 4 test pairs: over 0.004 s of the parallel step on 2 workers that is 1000 pairs/s,
    # next to the per-worker 2000 pairs/s each job's timing records.
    jobs = {job["estimator"]: job for job in run_meta["results"]}
    jobs["good"]["tasks"] = _tasks(2, 0.004)
    jobs["zero"]["tasks"] = _tasks(1, 0.002)
    text = leaderboard.markdown_table(run_meta, "toy")
    header, _, good, zero = _table_lines(text)
    assert header.endswith("| ms/pair | pairs/s | wall pairs/s (workers) |")
    assert good.endswith("| 0.5 | 2000 | 1000 (2) |")
    assert zero.endswith("| 0.5 | 2000 | – |")  # one worker: its pairs/s is its throughput
    assert "wall pairs/s (workers): for a job that ran on several workers" in text
    assert "per worker" in text

    jobs["good"]["tasks"] = _tasks(2, 0.004, reused=1)  # resumed: the step's time covers only some shards
    assert _table_lines(leaderboard.markdown_table(run_meta, "toy"))[2].endswith("| 2000 | – |")

    jobs["good"]["tasks"] = _tasks(2, 0.004)
    rendered = _terminal(run_meta, 300)
    assert "wall pairs/s (workers)" in rendered and "1000 (2)" in rendered


def test_report_of_a_parallel_run_read_back_from_disk(tmp_path):
    writer = results.RunWriter(tmp_path / "run", {"command": ["hmbench", "run"], "seed": 0, "protocol": PROTOCOL,
                                                  "datasets": {"toy": {"fingerprint": "f00dfeed", "dt_s": DT_S}}})
    job, frame = _ok("zero", np.zeros(4), {"name": "zero", "version": "1", "config": {}})
    job.tasks = _tasks(3, 0.001)
    writer.add_result(job, frame)
    writer.finish("complete")
    text = leaderboard.markdown_report(results.load(tmp_path / "run").meta)
    assert "| zero |" in text and text.count("4000 (3)") == 1
