"""The results of a run on disk: run.json and predictions.csv, written atomically, read back.

A run directory holds

- ``run.json``: schema version, hmbench version, times, status, command, seed, protocol,
  environment (``hmbench.environment``), datasets (fingerprints and whatever else the runner
  records) and one entry per estimator x dataset job (status, error, metrics, timing).
- ``predictions.csv``: one row per scored pair, columns ``CSV_COLUMNS`` (``PREDICTION_COLUMNS``,
  then the angular velocities, empty for estimators that give no direction).

``RunWriter`` appends each finished job's rows to predictions.csv and then rewrites
run.json, which records how many bytes of predictions.csv its jobs own
(``predictions_bytes``) and, per job, where its rows are, how many and their checksum
(``predictions_parts``, see ``integrity``): a run killed halfway through an append leaves
a tail that ``load`` and ``RunWriter.reopen`` ignore, and a file cut, changed or missing
since is a ``DamagedRun`` error, never read as whole. An interrupted run keeps everything
that finished; ``load`` reads both files back as pandas DataFrames.
"""

from __future__ import annotations

import copy
import io
import json
import math
import os
from dataclasses import dataclass, fields
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal, get_args

import pandas as pd

import hmbench
from hmbench.errors import HmbenchError
from hmbench.files import atomic_write_bytes, atomic_write_json, atomic_write_text, json_safe  # noqa: F401 (re-exported)
from hmbench.protocol import Protocol
from hmbench.results.integrity import DamagedRun, check_rows, owned_bytes, part, row_name  # noqa: F401 (re-exported)
from hmbench.results.metrics import Scores

#: The newest run.json this hmbench reads and writes: 2 names a run of several seeds' jobs by their
#: labels (``JobResult.label``), which an hmbench that reads only 1 would take for missing rows.
SCHEMA_VERSION = 2
#: What a run without ``seeds`` is written as: nothing in it needs more, so older hmbench read it.
ONE_SEED_SCHEMA_VERSION = 1
RUN_FILE = "run.json"
PREDICTIONS_FILE = "predictions.csv"
PREDICTION_COLUMNS = ("estimator", "dataset", "split", "pair_id", "dt_s", "truth_deg_s", "prediction_deg_s")
#: Angular velocities (rad/s, camera frame): truth where the dataset has it, predictions
#: where the estimator gives direction; empty otherwise.
OMEGA_COLUMNS = tuple(f"{who}_w{axis}_rad_s" for who in ("truth", "pred") for axis in "xyz")
CSV_COLUMNS = (*PREDICTION_COLUMNS, *OMEGA_COLUMNS)
FINAL_STATUSES = ("complete", "failed", "interrupted")
#: ``hmbench predict``'s CSV: these columns, ``wx/wy/wz`` only for estimators that give direction,
#: ``truth_deg_s`` only when a source has a sensor; the protocol's resolution closes every row.
PREDICT_BASE_COLUMNS = ("source", "pair_id", "t0_s", "t1_s", "speed_deg_s")
PREDICT_DIRECTION_COLUMNS = ("wx_rad_s", "wy_rad_s", "wz_rad_s")
PREDICT_TRUTH_COLUMN = "truth_deg_s"
PREDICT_TAIL_COLUMNS = ("estimator", "width_px", "height_px")
_REQUIRED_RUN_KEYS = ("schema_version", "status", "protocol", "datasets", "results")
_REQUIRED_JOB_KEYS = ("estimator", "dataset", "status")
_WRITER_KEYS = ("schema_version", "hmbench_version", "created", "finished", "status", "results", "predictions_bytes",
                "predictions_parts", "resumed")

#: How a job ended: it finished (ok), could not run on its dataset (skipped), failed, or was
#: interrupted. Set at construction or through ``JobResult.end``, never by assignment.
JobStatus = Literal["ok", "skipped", "failed", "interrupted"]
JOB_STATUSES: tuple[JobStatus, ...] = get_args(JobStatus)


def _check_status(status: str) -> None:
    if status not in JOB_STATUSES:
        raise ValueError(f"job status must be one of {', '.join(JOB_STATUSES)}, got {status!r}")


@dataclass
class JobResult:
    """One estimator x dataset job, as the runner reports it and run.json records it.

    Attributes:
        estimator, dataset: the job (the estimator's registry name, the dataset's label).
        status: one of ``JOB_STATUSES``; error: why a job is not ok (first line of it for
            the leaderboard), or None.
        plugin, plugin_version: the distribution that registered the estimator, and its
            installed version (None when it is not an installed distribution).
        estimator_info: ``Estimator.describe()`` (what keys caches and resumes) plus
            ``resolved_config``, every option with the defaults applied.
        paper: the estimator's ``PaperResult.to_dict()``, when it re-implements a method of
            the reference paper.
        trained_on: the label of the dataset a learned estimator trained on (its own, or
            ``--train-on``'s); None for estimators that do not train.
        metrics: ``Scores.to_dict()`` of an ok job; split, dt_s: the split scored and its
            median Δt, seconds.
        timing: setup, fit and estimate times, throughput, thread counts.
        tasks: how the estimate step was cut into tasks and how they went.
        raised_pairs: ``RaisedPairs.to_dict()`` when pairs raised and count as NaN.
        traceback: of a failure that looks like a bug (None for user errors).
        input_frames: frames the estimator sees per pair: 2 on the paper's two-frame track,
            Δt + 1 for clip estimators (``needs`` ``"clip"``); None in runs made before it
            was recorded (read as 2).
        retryable: for a failed or interrupted job, whether running it again may help
            (``run --resume``): True for an interrupt, a lost worker or memory that ran out,
            False for bad input or a bug; None for other jobs and older runs.
        seed: the training seed of one of a learned estimator's several seeds' jobs
            (``--seeds``); None in a one-seed run (its seed is the run's ``seed``) and for
            estimators that do not train from a seed, which run once.
        ensemble: set for a seed ensemble's job (``--ensemble``), which trained nothing: its
            prediction of each pair is the median of its seeds' (``seeds``, ``speed``,
            ``direction``: how); None for every other job.
    """

    estimator: str
    dataset: str
    status: JobStatus = "ok"
    error: str | None = None
    plugin: str | None = None
    plugin_version: str | None = None
    estimator_info: dict[str, Any] | None = None
    paper: dict[str, Any] | None = None
    trained_on: str | None = None
    metrics: dict[str, Any] | None = None
    split: str | None = None
    dt_s: float | None = None
    timing: dict[str, Any] | None = None
    tasks: dict[str, Any] | None = None
    raised_pairs: dict[str, Any] | None = None
    traceback: str | None = None
    input_frames: int | None = None
    retryable: bool | None = None
    seed: int | None = None
    ensemble: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        _check_status(self.status)

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "status" and "status" in self.__dict__:
            raise AttributeError("a job's status changes only through JobResult.end(status, error, ...)")
        super().__setattr__(name, value)

    def end(self, status: JobStatus, error: str | None, *, traceback: str | None = None,
            retryable: bool | None = None) -> JobResult:
        """Record how the job ended (not ok): its status, why, and for a failure the traceback
        of a bug and whether a resume may help. The one place a status changes; returns the job."""
        _check_status(status)
        object.__setattr__(self, "status", status)
        self.error = error
        if traceback is not None:
            self.traceback = traceback
        if retryable is not None:
            self.retryable = retryable
        return self

    @property
    def label(self) -> str:
        """The job's name, unique in its run: the estimator, ``(seed N)`` for one of several seeds,
        ``(median of K seeds)`` for an ensemble; its rows' ``estimator`` in predictions.csv."""
        return row_name({"estimator": self.estimator, "seed": self.seed, "ensemble": self.ensemble})

    @property
    def wme_deg(self) -> float | None:
        """The weighted mean error, degrees per Δt, of an ok job; None otherwise."""
        return None if self.metrics is None else self.metrics.get("wme_deg")

    def to_json(self) -> dict[str, Any]:
        """The job as run.json records it: the fields that are set, and the scores' headline."""
        out: dict[str, Any] = {"estimator": self.estimator, "dataset": self.dataset, "status": self.status,
                               "error": self.error}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name not in out and value is not None:
                out[f.name] = value
        if self.metrics is not None:
            out.update(wme_deg=self.metrics.get("wme_deg"), per_bin=self.metrics.get("per_bin"))
        return out

    @classmethod
    def from_json(cls, job: Any, where: str = "a job") -> JobResult:
        """A job of run.json read back; keys this hmbench does not know are passed over.

        Raises:
            HmbenchError: ``job`` is not an object with ``estimator``, ``dataset`` and a
                valid ``status``; the message starts with ``where``.
        """
        rerun = "re-run `hmbench run` for this directory"
        if not isinstance(job, dict) or any(k not in job for k in _REQUIRED_JOB_KEYS):
            raise HmbenchError(f"{where} lacks one of {', '.join(_REQUIRED_JOB_KEYS)}", hint=rerun)
        known = {f.name for f in fields(cls)}
        try:
            return cls(**{k: v for k, v in job.items() if k in known})
        except (TypeError, ValueError) as exc:
            raise HmbenchError(f"{where} is malformed: {exc}", hint=rerun) from None


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


class RunWriter:
    """Writes one run directory: appends each job's predictions, then rewrites run.json.

    Args:
        out_dir: the run directory; created if missing. Files of an earlier run there are
            replaced (``reopen`` continues one instead).
        meta: the run's description: at least ``protocol`` (dict or ``Protocol``); usually
            ``command``, ``seed``, ``environment`` (see ``environment()``) and ``datasets``
            (label -> dict with ``fingerprint`` and, for the leaderboard, ``dt_s``).

    Attributes:
        meta: the run.json document; changes to it (say ``meta["datasets"][label] = ...``)
            are written with the next ``add_result`` or ``finish``.
    """

    def __init__(self, out_dir: Path, meta: dict[str, Any]):
        if "protocol" not in meta:
            raise ValueError("RunWriter meta needs a 'protocol'")
        reserved = sorted(set(meta) & set(_WRITER_KEYS))
        if reserved:
            raise ValueError(f"RunWriter sets {', '.join(reserved)} itself; leave them out of meta")
        self.path = Path(out_dir)
        self.path.mkdir(parents=True, exist_ok=True)
        protocol = meta["protocol"]
        header = pd.DataFrame(columns=list(CSV_COLUMNS)).to_csv(index=False).encode("utf-8")
        atomic_write_bytes(self.path / PREDICTIONS_FILE, header)
        self.meta: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION if len(meta.get("seeds") or ()) > 1 else ONE_SEED_SCHEMA_VERSION,
            "hmbench_version": hmbench.__version__,
            "created": _now(),
            "finished": None,
            "status": "running",
            "command": None,
            "seed": None,
            "datasets": {},
            **meta,
            "protocol": protocol.to_dict() if isinstance(protocol, Protocol) else protocol,
            "results": [],
            "predictions_bytes": len(header),
            "predictions_parts": [part(0, header, 0)],
        }
        atomic_write_json(self.path / RUN_FILE, self.meta)

    @classmethod
    def reopen(cls, run_dir: Path, keep_statuses: tuple[str, ...], environment: dict[str, Any] | None = None,
               ) -> RunWriter:
        """Continue the run in ``run_dir``: its jobs with ``keep_statuses`` stay as they are,
        the others are dropped (to be run again), and the run is marked running again, with
        the time and ``environment`` of this resumption added to ``resumed``.

        predictions.csv is cut back to the bytes run.json accounts for (dropped jobs never
        have rows there: a job's rows are appended only once it finished).

        Raises:
            HmbenchError: run.json is missing or unreadable, or records no
                ``predictions_bytes`` (an older hmbench wrote it).
            DamagedRun: predictions.csv is missing, cut or changed since (``load``'s checks).
        """
        writer = cls.__new__(cls)
        writer.path = Path(run_dir)
        path = writer.path / RUN_FILE
        meta = _read_run_json(path)
        csv = writer.path / PREDICTIONS_FILE
        owned = meta.get("predictions_bytes")
        if not isinstance(owned, int):
            raise HmbenchError(f"{path} does not say how much of {PREDICTIONS_FILE} it owns (no 'predictions_bytes'): "
                               f"it was written by an older hmbench", hint="start a new run with --out NEW_DIR")
        _read_predictions(csv, path, meta)  # kept jobs must have their rows, whole
        if csv.stat().st_size > owned:  # the tail of a job that was being appended when the run died
            with open(csv, "r+b") as f:
                f.truncate(owned)
        meta["results"] = [job for job in meta["results"] if job.get("status") in keep_statuses]
        meta.update(status="running", finished=None,
                    resumed=[*meta.get("resumed", []), {"at": _now(), "environment": environment}])
        writer.meta = meta
        atomic_write_json(path, meta)
        return writer

    @property
    def run_meta(self) -> dict[str, Any]:
        """A JSON-safe copy of run.json as last written or about to be."""
        return json_safe(self.meta)

    def add_result(self, result: JobResult, predictions: pd.DataFrame | None) -> None:
        """Append one job and its prediction rows, then write.

        Args:
            result: the job; ``metrics`` is ``Scores.to_dict()`` when its status is ``"ok"``.
            predictions: rows for predictions.csv, with at least ``PREDICTION_COLUMNS`` and
                no columns outside ``CSV_COLUMNS``.
        """
        if not isinstance(result, JobResult):
            raise TypeError(f"add_result takes a JobResult, not {type(result).__name__}")
        if predictions is not None:
            absent = [c for c in PREDICTION_COLUMNS if c not in predictions.columns]
            if absent:
                raise ValueError(f"predictions lack column(s) {', '.join(absent)}")
            unknown = [c for c in predictions.columns if c not in CSV_COLUMNS]
            if unknown:
                raise ValueError(f"predictions have column(s) {', '.join(unknown)} outside {', '.join(CSV_COLUMNS)}")
            self._append_predictions(predictions, result)
        self.meta["results"].append(copy.deepcopy(result.to_json()))
        atomic_write_json(self.path / RUN_FILE, self.meta)

    def finish(self, status: str) -> None:
        """Record how the run ended (``"complete"``, ``"failed"`` or ``"interrupted"``) and write."""
        if status not in FINAL_STATUSES:
            raise ValueError(f"status must be one of {', '.join(FINAL_STATUSES)}, got {status!r}")
        self.meta["status"] = status
        self.meta["finished"] = _now()
        atomic_write_json(self.path / RUN_FILE, self.meta)

    def _append_predictions(self, predictions: pd.DataFrame, result: JobResult) -> None:
        # Rows first, on disk, then run.json: run.json never names a job whose rows are not
        # there, and the bytes it owns end at a whole job.
        rows = predictions.reindex(columns=list(CSV_COLUMNS)).to_csv(index=False, header=False).encode("utf-8")
        offset = self.meta["predictions_bytes"]
        with open(self.path / PREDICTIONS_FILE, "r+b") as f:
            f.seek(offset)
            f.write(rows)
            f.truncate()
            f.flush()
            os.fsync(f.fileno())
        self.meta["predictions_bytes"] += len(rows)
        if "predictions_parts" in self.meta:  # absent in a resumed run an older hmbench wrote
            self.meta["predictions_parts"].append(part(offset, rows, len(predictions), result.label,
                                                       result.dataset))


@dataclass
class Run:
    """A run read back from its directory.

    Attributes:
        path: the run directory.
        meta: the run.json document.
        results: one row per job: ``estimator`` (the job's ``JobResult.label``, as in
            predictions.csv), ``dataset, status, error``, the scores
            (``n, coverage, wme_deg, wme_ci95_lo_deg, wme_ci95_hi_deg, nonempty_bins,
            mae_deg, rmse_deg, pearson_r``; NaN for jobs without metrics) and the timing
            (``setup_s, fit_s, ms_per_pair`` (wall, median over batches),
            ``ms_per_pair_cpu, pairs_per_s``), then ``seed`` (NaN but for one of several
            seeds) and ``ensemble`` (whether it is a seed ensemble).
        per_bin: one row per job with metrics and bin: ``estimator, dataset, lo_deg,
            hi_deg, count, mae_deg, std_deg, overflow``; the overflow bin has ``hi_deg`` inf.
        predictions: predictions.csv.
        protocol: the protocol the run used.
    """

    path: Path
    meta: dict[str, Any]
    results: pd.DataFrame
    per_bin: pd.DataFrame
    predictions: pd.DataFrame
    protocol: Protocol


_TIMING_COLUMNS = {"setup_s": "setup_s", "fit_s": "fit_s", "ms_per_pair": "ms_per_pair_wall",
                   "ms_per_pair_cpu": "ms_per_pair_cpu", "pairs_per_s": "pairs_per_s"}


def load(run_dir: Path) -> Run:
    """Read a run directory written by ``RunWriter``, checked against what run.json records.

    Raises:
        HmbenchError: the directory or run.json is missing, run.json is not valid JSON or
            lacks required keys, its schema is newer than this hmbench reads, or
            predictions.csv lacks required columns. The message names the file.
        DamagedRun: predictions.csv is missing, cut short or changed since the run wrote
            it (``integrity``); the message says which rows of which jobs.
    """
    run_dir = Path(run_dir)
    meta = read_meta(run_dir)
    jobs = [_job_row(job, i, run_dir / RUN_FILE) for i, job in enumerate(meta["results"])]
    rows = [row for row, _ in jobs]
    bins = [b for _, job_bins in jobs for b in job_bins]
    return Run(
        path=run_dir,
        meta=meta,
        results=pd.DataFrame(rows, columns=_result_columns()),
        per_bin=pd.DataFrame(bins, columns=["estimator", "dataset", "lo_deg", "hi_deg", "count", "mae_deg",
                                            "std_deg", "overflow"]),
        predictions=_read_predictions(run_dir / PREDICTIONS_FILE, run_dir / RUN_FILE, meta),
        protocol=_protocol(meta, run_dir / RUN_FILE),
    )


def read_meta(run_dir: Path) -> dict[str, Any]:
    """run.json of ``run_dir``, checked as ``load`` checks it (without reading predictions.csv).

    Raises:
        HmbenchError: as ``load``, for run.json.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise HmbenchError(f"results directory {run_dir} does not exist",
                           hint="pass a directory written by `hmbench run` (it holds run.json)")
    return _read_run_json(run_dir / RUN_FILE)


def _read_run_json(path: Path) -> dict[str, Any]:
    rerun = "re-run `hmbench run` for this directory"
    if not path.is_file():
        raise HmbenchError(f"{path} is missing: this is not a run directory, or the run never started",
                           hint="pass a directory written by `hmbench run`")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise HmbenchError(f"{path} is not valid JSON ({exc}); it is truncated or half-written", hint=rerun) from None
    if not isinstance(meta, dict):
        raise HmbenchError(f"{path} does not hold a JSON object", hint=rerun)
    version = meta.get("schema_version")
    if isinstance(version, int) and version > SCHEMA_VERSION:
        raise HmbenchError(f"{path} has schema version {version}; this hmbench {hmbench.__version__} reads "
                           f"up to {SCHEMA_VERSION}", hint="upgrade hmbench")
    missing = [k for k in _REQUIRED_RUN_KEYS if k not in meta]
    if missing:
        raise HmbenchError(f"{path} lacks required key(s) {', '.join(missing)}", hint=rerun)
    if not isinstance(version, int) or version < 1:
        raise HmbenchError(f"{path} has an invalid schema_version {version!r}", hint=rerun)
    if not isinstance(meta["results"], list):
        raise HmbenchError(f"{path}: 'results' is not a list", hint=rerun)
    return meta


def _result_columns() -> list[str]:
    return ["estimator", "dataset", "status", "error", "n", "coverage", "wme_deg", "wme_ci95_lo_deg",
            "wme_ci95_hi_deg", "nonempty_bins", "mae_deg", "rmse_deg", "pearson_r", *_TIMING_COLUMNS, "seed",
            "ensemble"]


def _job_row(raw: Any, i: int, path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """One row of ``Run.results`` and the job's rows of ``Run.per_bin``."""
    job = JobResult.from_json(raw, f"{path}: results[{i}]")
    row: dict[str, Any] = {"estimator": job.label, "dataset": job.dataset, "status": job.status, "error": job.error,
                           "seed": _number(job.seed), "ensemble": job.ensemble is not None}
    timing = job.timing or {}
    row.update({col: _number(timing.get(key)) for col, key in _TIMING_COLUMNS.items()})
    where = f"{path}: results[{i}] ({job.label} on {job.dataset})"
    if job.metrics is None:
        if job.status == "ok":
            raise HmbenchError(f"{where} is ok but has no metrics", hint="re-run `hmbench run` for this directory")
        return row, []
    try:
        scores = Scores.from_dict(job.metrics)
    except (KeyError, TypeError, ValueError) as exc:
        raise HmbenchError(f"{where} has malformed metrics ({type(exc).__name__}: {exc})",
                           hint="re-run `hmbench run` for this directory") from None
    row.update(n=scores.n, coverage=scores.coverage, wme_deg=scores.wme_deg, wme_ci95_lo_deg=scores.wme_ci95_deg[0],
               wme_ci95_hi_deg=scores.wme_ci95_deg[1], nonempty_bins=scores.nonempty_bins, mae_deg=scores.mae_deg,
               rmse_deg=scores.rmse_deg, pearson_r=scores.pearson_r)
    bins = [{"estimator": job.label, "dataset": job.dataset, "lo_deg": b.lo_deg, "hi_deg": b.hi_deg,
             "count": b.count, "mae_deg": b.mae_deg, "std_deg": b.std_deg, "overflow": overflow}
            for b, overflow in [*((b, False) for b in scores.per_bin), (scores.overflow, True)]]
    return row, bins


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def _protocol(meta: dict[str, Any], path: Path) -> Protocol:
    try:
        return Protocol.from_dict(meta["protocol"])
    except (KeyError, TypeError, ValueError) as exc:
        raise HmbenchError(f"{path}: 'protocol' is malformed ({type(exc).__name__}: {exc})",
                           hint="re-run `hmbench run` for this directory") from None


def _read_predictions(path: Path, run_file: Path, meta: dict[str, Any]) -> pd.DataFrame:
    """predictions.csv, up to the bytes run.json accounts for (all of it when it does not
    say), checked against run.json's records (``integrity``)."""
    data = owned_bytes(path, run_file, meta)
    try:
        table = pd.read_csv(io.BytesIO(data), dtype={"pair_id": str, "estimator": str, "dataset": str})
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise HmbenchError(f"{path} is not a readable CSV ({type(exc).__name__}: {exc})",
                           hint="re-run `hmbench run` for this directory") from None
    missing = [c for c in PREDICTION_COLUMNS if c not in table.columns]
    if missing:
        raise HmbenchError(f"{path} lacks column(s) {', '.join(missing)}",
                           hint=f"predictions.csv needs the columns {', '.join(PREDICTION_COLUMNS)}")
    check_rows(table, path, run_file, meta)
    return table
