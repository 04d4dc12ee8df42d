"""A job's evaluation as scores and rows: what run.json and predictions.csv record of it.

``score_evaluation`` turns an ``Evaluation`` (truth and predictions in deg/s) into the
paper's metrics in degrees per Δt; ``predictions_frame`` into predictions.csv's rows.
``hmbench run`` scores its own jobs with them, and ``hmbench score`` predictions made
elsewhere, so both score alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from hmbench.engine.evaluation import Evaluation
from hmbench.protocol import Protocol
from hmbench.results import metrics

BOOTSTRAP_RESAMPLES = 1000


def score_evaluation(ev: Evaluation, protocol: Protocol, seed: int) -> dict[str, Any]:
    """Metrics of an evaluation in degrees per Δt (the paper's unit), JSON-safe."""
    truth_deg = ev.truth_deg_s * ev.dt_s
    pred_deg = ev.prediction_deg_s * ev.dt_s
    scores = metrics.score(truth_deg, pred_deg, protocol.bin_edges_deg, seed=seed,
                           n_boot=BOOTSTRAP_RESAMPLES).to_dict()
    if ev.truth_omega_rad_s is not None and ev.prediction_omega_rad_s is not None:
        to_deg = np.degrees(ev.dt_s)[:, None]
        scores["axis"] = metrics.axis_errors(ev.truth_omega_rad_s * to_deg, ev.prediction_omega_rad_s * to_deg)
    return scores


def predictions_frame(ev: Evaluation, estimator: str, dataset: str, split: str) -> pd.DataFrame:
    """The rows of predictions.csv for one job."""
    frame = pd.DataFrame({
        "estimator": estimator,
        "dataset": dataset,
        "split": split,
        "pair_id": ev.pair_ids,
        "dt_s": ev.dt_s,
        "truth_deg_s": ev.truth_deg_s,
        "prediction_deg_s": ev.prediction_deg_s,
    })
    for name, arr in (("truth", ev.truth_omega_rad_s), ("pred", ev.prediction_omega_rad_s)):
        if arr is not None:
            for i, axis in enumerate("xyz"):
                frame[f"{name}_w{axis}_rad_s"] = arr[:, i]
    return frame
