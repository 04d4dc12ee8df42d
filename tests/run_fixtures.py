"""Small run directories for report, figure and compare tests, written with RunWriter.

``write_run`` scores made-up predictions (no estimator runs), so a run takes milliseconds.
``RotatingDataset`` is a dataset plugin whose test pairs are real rotating textured frames
(``tests.helpers_images``), for the figure that computes optical flow.
"""

from __future__ import annotations

import types
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

import hmbench
from hmbench import plugins, results
from hmbench.protocol import Protocol
from hmbench.results.metrics import score
from tests.helpers_images import DT_S, random_pairs

PROTOCOL = Protocol(bin_edges_deg=(0.0, 5.0, 10.0, 15.0))
ENV: dict[str, Any] = {
    "versions": {"hmbench": "0.1.0", "python": "3.11.7", "torch": "2.13.0", "opencv": "4.10.0", "numpy": "2.1.0"},
    "platform": "Linux-test", "cpu_model": "Test CPU", "logical_cpus": 2, "torch_threads": 2, "opencv_threads": 2,
    "hostname": "box-a", "git_commit": "abc123", "git_dirty": False,
}
TIMING = {"setup_s": 0.1, "fit_s": 0.0, "ms_per_pair_wall": 0.5, "ms_per_pair_cpu": 0.4, "pairs_per_s": 2000.0,
          "torch_threads": 2, "opencv_threads": 2, "batches": 1}


def toy_truth_deg(n: int = 60, seed: int = 0) -> np.ndarray:
    """(n,) degrees per Δt, skewed towards slow motion like real head speeds, some overflow (>= 15)."""
    rng = np.random.default_rng(seed)
    return np.minimum(rng.exponential(4.0, n), 25.0)


def job(estimator: str, truth_deg: np.ndarray, pred_deg: np.ndarray, *, dataset: str = "toy",
        protocol: Protocol = PROTOCOL, pairs_per_s: float = 2000.0,
        info: Mapping[str, Any] | None = None) -> tuple[results.JobResult, pd.DataFrame]:
    """One ok job (as the runner records it) and its predictions.csv rows."""
    metrics = score(truth_deg, pred_deg, protocol.bin_edges_deg, seed=0, n_boot=200).to_dict()
    timing = {**TIMING, "pairs_per_s": pairs_per_s, "ms_per_pair_wall": 1e3 / pairs_per_s}
    result = results.JobResult(estimator, dataset, estimator_info=dict(info or {"name": estimator, "version": "1",
                                                                                 "config": {}}),
                               metrics=metrics, timing=timing)
    frame = pd.DataFrame({"estimator": estimator, "dataset": dataset, "split": "test",
                          "pair_id": [f"p{i:03d}" for i in range(len(truth_deg))], "dt_s": DT_S,
                          "truth_deg_s": truth_deg / DT_S, "prediction_deg_s": pred_deg / DT_S})
    return result, frame


def write_run(out_dir: Path, predictions: Mapping[str, np.ndarray], *, truth_deg: np.ndarray | None = None,
              protocol: Protocol = PROTOCOL, env: Mapping[str, Any] | None = None, dataset: str = "toy",
              dataset_meta: Mapping[str, Any] | None = None, speeds: Mapping[str, float] | None = None,
              failed: Mapping[str, str] | None = None, limit: int | None = None, status: str = "complete",
              papers: Mapping[str, Mapping[str, Any]] | None = None) -> Path:
    """A finished run directory: one ok job per entry of ``predictions`` (degrees per Δt), then failures;
    ``papers`` gives jobs the paper record their estimator declares (``PaperResult.to_dict()``)."""
    truth = toy_truth_deg() if truth_deg is None else truth_deg
    writer = results.RunWriter(out_dir, {
        "command": ["hmbench", "run", "--datasets", dataset], "seed": 0, "protocol": protocol, "limit": limit,
        "bootstrap_resamples": 200, "environment": dict(env or ENV),
        "datasets": {dataset: dict(dataset_meta or {"fingerprint": "f00dfeed", "version": "1", "dt_s": DT_S})},
    })
    for name, pred in predictions.items():
        result, frame = job(name, truth, np.asarray(pred, dtype=float), dataset=dataset, protocol=protocol,
                            pairs_per_s=(speeds or {}).get(name, 2000.0))
        if name in (papers or {}):
            result.paper = dict(papers[name])
        writer.add_result(result, frame)
    for name, error in (failed or {}).items():
        writer.add_result(results.JobResult(name, dataset, "failed", error), None)
    writer.finish(status)
    return Path(out_dir)


class RotatingDataset(hmbench.Dataset):
    """Rotating textured scenes with exact truth at 128x128; ``arg`` is the number of pairs per split."""

    name = "rotating-toy"
    provides = frozenset({"camera", "angular_velocity"})

    def _n(self, limit: int | None) -> int:
        n = int(self.arg or 24)
        return n if limit is None else min(n, limit)

    def pairs(self, split: str, protocol: Protocol, limit: int | None = None) -> Iterator[hmbench.Pair]:
        yield from random_pairs(self._n(limit), max_deg_per_dt=20.0, seed=0 if split == "train" else 1)

    def count(self, split: str, protocol: Protocol, limit: int | None = None) -> int:
        return self._n(limit)


def register_rotating_dataset() -> str:
    """Register ``RotatingDataset`` as a plugin; returns the plugin name for ``plugins.unregister_plugin``."""
    module = types.ModuleType("rotating_toy_plugin")
    module.register_datasets = hmbench.hookimpl(lambda register: register(RotatingDataset))
    plugins.register_plugin(module, "rotating_toy_plugin", "rotating-toy-dist")
    return "rotating_toy_plugin"
