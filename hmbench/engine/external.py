"""``hmbench score``'s work: predictions made outside hmbench scored as ``hmbench run`` scores its own.

``score_file`` reads the file (``submission.read_submission``), opens each dataset, reads
the truth of its test split under the protocol and ``--limit`` (``Dataset.pair_truths``:
without rendering where the dataset can), lines each job's rows up with it
(``submission.match``) and scores the result with ``scoring.score_evaluation`` and
``scoring.predictions_frame``, the functions ``hmbench run`` uses, with the same seed and
bootstrap. Everything is checked and scored before anything is written; then the run
folder (run.json, predictions.csv, written by ``RunWriter``) appears in one rename, so
``hmbench report``, ``compare`` and ``hmbench.results.load`` read it as any run's.
run.json records where the predictions came from (``scored_from``: the file, its SHA-256,
its rows, and per job the missing, extra and repeated pair ids).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hmbench import results
from hmbench.dataset import TEST_SPLIT, Dataset, PairTruth, dataset_label
from hmbench.engine import environment
from hmbench.engine.runner import dataset_meta
from hmbench.engine.scoring import BOOTSTRAP_RESAMPLES, predictions_frame, score_evaluation
from hmbench.engine.submission import IdReport, Submission, check_resolution, direction_mismatch, match, read_submission
from hmbench.errors import HmbenchError
from hmbench.files import write_dir_atomically
from hmbench.protocol import Protocol
from hmbench.registry import Entry
from hmbench.reporter import Reporter
from hmbench.results import folders


@dataclass
class ScoredJob:
    """One estimator x dataset job of a predictions file, scored."""

    result: results.JobResult
    rows: pd.DataFrame
    ids: IdReport


def score_file(path: Path, datasets: list[tuple[Entry, str | None]], protocol: Protocol, limit: int | None,
               seed: int, out_dir: Path, name: str | None = None, command: list[str] | None = None,
               reporter: Reporter | None = None, overwrite: bool = False) -> list[results.JobResult]:
    """Score the predictions in ``path`` on the test splits of ``datasets`` into the run folder ``out_dir``.

    Args:
        path: the CSV (see docs/score.md); name: the estimator of a file without an
            ``estimator`` column (None: the file's stem).
        datasets: (registry entry, ARG) per ``--datasets`` item.
        protocol, limit: the test pairs scored (as ``hmbench run``'s); seed: the bootstrap's.
        out_dir: must not exist or be empty (or hold a run, with ``overwrite``: it is then
            replaced whole); it appears whole at the end.
        command: what run.json records as the command.

    Returns:
        The jobs, one per (estimator, dataset) of the file, in the file's order.

    Raises:
        HmbenchError: a bad file (``read_submission``, ``match``), a dataset that does not
            open or has no scorable pairs, a dataset given that no row is for, or an
            ``out_dir`` that holds files; nothing is written then.
    """
    reporter = reporter or Reporter()
    labels = list(dict.fromkeys(dataset_label(entry.name, arg) for entry, arg in datasets))
    submission = read_submission(path, name, labels)
    check_resolution(submission, protocol.width, protocol.height)
    if submission.ignored_columns:
        reporter.message(f"{path}: ignored column(s) {', '.join(submission.ignored_columns)}")
    unused = [label for label in labels if label not in {d for _, d in submission.jobs}]
    if unused:
        raise HmbenchError(f"{path} has no rows for dataset {', '.join(unused)}",
                           hint="leave it out of --datasets, or add its rows (with a dataset column)")
    folders.check_new_run_dir(out_dir, overwrite, resumable=False)
    opened = {dataset_label(entry.name, arg): (entry, arg) for entry, arg in datasets}
    metas: dict[str, dict[str, Any]] = {}
    jobs: list[ScoredJob] = []
    for label in labels:
        dataset = _open(*opened[label], label)
        truths = _scored_truths(dataset, protocol, limit)
        metas[label] = dataset_meta(dataset, protocol, limit)
        for estimator in [e for e, d in submission.jobs if d == label]:
            jobs.append(_score_job(submission, estimator, dataset, truths, protocol, seed, reporter))
            metas[label].setdefault("dt_s", jobs[-1].result.dt_s)
    meta = {"command": command, "cwd": str(Path.cwd()), "seed": seed, "protocol": protocol.to_dict(), "limit": limit,
            "bootstrap_resamples": BOOTSTRAP_RESAMPLES, "environment": environment.environment(), "datasets": metas,
            "scored_from": {**submission.describe(),
                            "jobs": [{"estimator": j.result.estimator, "dataset": j.result.dataset, **j.ids.to_dict()}
                                     for j in jobs]}}

    def write(folder: Path) -> None:
        writer = results.RunWriter(folder, meta)
        for job in jobs:
            writer.add_result(job.result, job.rows)
        writer.finish("complete")

    if folders.holds_run(out_dir):  # with overwrite (checked above): replaced whole
        folders.remove_run(out_dir)
    if out_dir.exists():
        out_dir.rmdir()  # empty (checked above): the run appears in its place in one rename
    write_dir_atomically(out_dir, write)
    return [job.result for job in jobs]


def _open(entry: Entry, arg: str | None, label: str) -> Dataset:
    try:
        dataset: Dataset = entry.load()(arg)
    except HmbenchError:
        raise
    except Exception as exc:  # noqa: BLE001 - a plugin's own error, said as the user's problem
        raise HmbenchError(f"dataset {label} does not open: {type(exc).__name__}: {exc}",
                           hint="check the dataset argument (hmbench list shows the datasets)") from None
    return dataset


def _scored_truths(dataset: Dataset, protocol: Protocol, limit: int | None) -> list[PairTruth]:
    """The test split's pairs that ``hmbench run`` scores (those with truth), in order."""
    if TEST_SPLIT not in dataset.splits:
        raise HmbenchError(f"dataset {dataset.label} has no {TEST_SPLIT} split to score against",
                           hint="score against a dataset with ground truth (hmbench list shows them)")
    truths = [t for t in dataset.pair_truths(TEST_SPLIT, protocol, limit) if t.truth_deg_s is not None]
    if not truths:
        raise HmbenchError(f"{dataset.label} has no scorable pairs in its {TEST_SPLIT} split under this protocol",
                           hint="check --frame-step and the dataset argument")
    return truths


def _score_job(submission: Submission, estimator: str, dataset: Dataset, truths: list[PairTruth],
               protocol: Protocol, seed: int, reporter: Reporter) -> ScoredJob:
    job = f"{estimator} on {dataset.label}"
    ev, ids = match(truths, submission.rows_of(estimator, dataset.label), submission, job)
    reporter.message(f"{job}: {ids.describe()}")
    off, first = direction_mismatch(ev)
    if off:
        reporter.message(f"warning: {job}: on {off:,} pair(s) speed_deg_s is not the norm of (wx, wy, wz)_rad_s in "
                         f"deg/s (the first: {first}); the speed is scored as given, the three for the axis errors: "
                         "check that they are in rad/s")
    # The file is what identifies a method hmbench did not run (the leaderboard shows "config").
    info = {"name": estimator, "config": {"predictions_file": submission.path.name,
                                          "sha256": submission.sha256[:16]}}
    result = results.JobResult(estimator, dataset.label, estimator_info=info,
                               metrics=score_evaluation(ev, protocol, seed), split=TEST_SPLIT,
                               dt_s=float(np.median(ev.dt_s)))
    return ScoredJob(result, predictions_frame(ev, estimator, dataset.label, TEST_SPLIT), ids)
