"""A seed ensemble (``--ensemble``): one more job per learned estimator, made of its seeds' predictions.

The ensemble of an estimator's K seeds is one model: for each pair, its speed is the median of
the seeds' speeds, over the seeds that answered (NaN where none did), and, where the estimator
gives direction, its angular velocity is the component-wise median of the seeds' (rad/s).

Convention: angular velocities in the camera frame (x right, y down, z forward), as
``Pair.angular_velocity``. The component-wise median, rather than the geodesic median on
SO(3)'s tangent space: a pair's rotation over Δt is small (tens of degrees at most), where
rotation vectors compose almost as vectors add, so the two medians differ by second-order
terms; the component-wise one needs no iteration, is exact (for three seeds, each axis's middle
value), and one seed's wild axis cannot move it. The speed is the median of the speeds, not the
norm of the median vector, so the number the leaderboard scores is what the seeds' speeds say.

It trains and estimates nothing: its ``Evaluation`` is built from its seeds' rows of
predictions.csv and scored as any job is (``scoring``), under the name
``NAME (median of K seeds)`` and with ``ensemble`` recorded in run.json. A seed that did not
finish fails it; ``--resume`` makes it again once that seed has run.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hmbench import results
from hmbench.dataset import TEST_SPLIT
from hmbench.engine.evaluation import Evaluation
from hmbench.engine.plan import RunPlan
from hmbench.engine.scoring import predictions_frame, score_evaluation
from hmbench.engine.seeds import JobSpec
from hmbench.results.paired import aligned

#: What run.json's ``ensemble`` says of how the seeds' predictions were combined.
SPEED = "median of the seeds' speeds, over those that answered"
DIRECTION = "component-wise median of the seeds' angular velocities (camera axes)"


class SeedRows:
    """The rows of a dataset's jobs for its ensembles: this run's kept in memory, a resumed run's kept
    jobs read from predictions.csv (once, when first asked for)."""

    def __init__(self, run_dir: Path, dataset: str):
        self.run_dir, self.dataset = Path(run_dir), dataset
        self.rows: dict[str, pd.DataFrame] = {}
        self._on_disk: pd.DataFrame | None = None

    def keep(self, label: str, rows: pd.DataFrame | None) -> None:
        if rows is not None:
            self.rows[label] = rows

    def of(self, label: str) -> pd.DataFrame | None:
        """Job ``label``'s rows on the dataset; None when it has none."""
        if label in self.rows:
            return self.rows[label]
        if self._on_disk is None:
            table = results.load(self.run_dir).predictions
            self._on_disk = table[table["dataset"] == self.dataset]
        rows = self._on_disk[self._on_disk["estimator"] == label]
        return rows if len(rows) else None


def ensemble_job(spec: JobSpec, dataset: str, jobs: Sequence[results.JobResult],
                 rows_of: Callable[[str], pd.DataFrame | None], plan: RunPlan
                 ) -> tuple[results.JobResult, pd.DataFrame | None]:
    """The ensemble job ``spec`` on ``dataset``, from its seeds' finished ``jobs`` and their rows.

    Args:
        spec: the ensemble's job (``spec.ensemble``: its seeds).
        dataset: the dataset label.
        jobs: the run's jobs so far; the seeds' are found by estimator, seed and dataset.
        rows_of: a job label's rows of predictions.csv on ``dataset`` (None when it has none).
        plan: the run's plan (protocol and bootstrap seed).

    Returns:
        The job (``failed`` when a seed did not finish or its rows are missing) and its rows.
    """
    name = spec.entry.name
    result = results.JobResult(name, dataset, plugin=spec.entry.plugin, ensemble={
        "seeds": list(spec.ensemble), "speed": SPEED, "direction": DIRECTION})
    members: list[tuple[results.JobResult, pd.DataFrame]] = []
    for seed in spec.ensemble:
        job = next((j for j in reversed(jobs) if j.estimator == name and j.seed == seed and j.dataset == dataset
                    and j.ensemble is None), None)
        rows = rows_of(job.label) if job is not None and job.status == "ok" else None
        if job is None or rows is None:
            why = "did not run" if job is None else ("has no predictions" if job.status == "ok" else job.status)
            return result.end("failed", f"needs every seed's predictions: {name} (seed {seed}) {why}"), None
        members.append((job, rows))
    ev = _median_evaluation([rows for _, rows in members])
    if ev is None:
        return result.end("failed", "its seeds' predictions are not of the same pairs"), None
    first = members[0][0]
    result.trained_on, result.input_frames, result.split, result.dt_s = (
        first.trained_on, first.input_frames, TEST_SPLIT, float(np.median(ev.dt_s)))
    result.metrics = score_evaluation(ev, plan.protocol, plan.seed)
    result.timing = _timing([job for job, _ in members])
    return result, predictions_frame(ev, result.label, dataset, TEST_SPLIT)


def _median_evaluation(frames: list[pd.DataFrame]) -> Evaluation | None:
    """The seeds' rows as one evaluation of their medians; None when they are not of the same pairs."""
    ids = [str(i) for i in frames[0]["pair_id"]]
    columns: dict[str, list[np.ndarray]] = {}
    for frame in frames:
        frame_ids = [str(i) for i in frame["pair_id"]]
        for column in ("prediction_deg_s", *(f"pred_w{axis}_rad_s" for axis in "xyz")):
            values = frame[column].to_numpy(dtype=np.float64) if column in frame else np.full(len(frame), np.nan)
            put = aligned(ids, frame_ids, values)
            if put is None:
                return None
            columns.setdefault(column, []).append(put)
    first = frames[0]
    truth_omega = _vectors(first, "truth")
    speeds = _median(columns["prediction_deg_s"])
    omegas = np.stack([_median(columns[f"pred_w{axis}_rad_s"]) for axis in "xyz"], axis=1)
    return Evaluation(pair_ids=ids, dt_s=first["dt_s"].to_numpy(dtype=np.float64),
                      truth_deg_s=first["truth_deg_s"].to_numpy(dtype=np.float64), prediction_deg_s=speeds,
                      truth_omega_rad_s=truth_omega,
                      prediction_omega_rad_s=omegas if np.isfinite(omegas).any() else None)


def _median(values: list[np.ndarray]) -> np.ndarray:
    """(N,) the median over the seeds of each pair's finite values; NaN where no seed has one."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # "All-NaN slice": a pair no seed answered
        result: np.ndarray = np.nanmedian(np.stack(values), axis=0)
    return result


def _vectors(frame: pd.DataFrame, who: str) -> np.ndarray | None:
    """(N, 3) rad/s of predictions.csv's ``{who}_w*_rad_s`` columns, or None when they are empty."""
    names = [f"{who}_w{axis}_rad_s" for axis in "xyz"]
    if not all(n in frame for n in names):
        return None
    values = frame[names].to_numpy(dtype=np.float64)
    return values if np.isfinite(values).any() else None


def _timing(members: list[results.JobResult]) -> dict[str, Any]:
    """The ensemble runs every seed: its time per pair is the sum of theirs."""
    walls = [(j.timing or {}).get("ms_per_pair_wall") for j in members]
    rates = [(j.timing or {}).get("pairs_per_s") for j in members]
    wall = sum(w for w in walls if isinstance(w, (int, float))) if all(isinstance(w, (int, float)) for w in walls) \
        else None
    positive = [float(r) for r in rates if isinstance(r, (int, float)) and r > 0]
    rate = 1.0 / sum(1.0 / r for r in positive) if len(positive) == len(rates) else None
    return {"setup_s": 0.0, "fit_s": 0.0, "ms_per_pair_wall": wall, "pairs_per_s": rate,
            "of_seeds": "ms/pair and pairs/s of running all its seeds"}
