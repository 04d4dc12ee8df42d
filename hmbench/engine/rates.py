"""Rates measured on this machine: how long an estimator's fit and estimate step took here.

Every fit that ran (a cache miss) and every estimate step records its time in hmbench's cache
(``rates/<machine>/<estimator>.json``: the CPU model and core count name the machine, so a
cache shared between machines keeps each one's own), and ``expected_fit_s`` reads it back
for the next forecast (``hmbench.engine.costs``). An estimator that never trained here is
estimated from what it declares (``Estimator.typical_fit_s`` and
``typical_estimate_s_per_pair``: seconds on the reference machine), scaled by a short
measurement of this machine's speed (``machine_speed``).
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

from hmbench import cache, files
from hmbench.engine.environment import cpu_model
from hmbench.estimator import Estimator

RATES_KIND = "rates"
#: ``machine_speed``'s work (a float32 matrix product, the best of ``_CALIBRATION_ROUNDS``), and
#: its time on the reference machine that the built-in estimators' typical figures were
#: measured on (the 2-core Intel Xeon of ``hmbench_estimators/reference_rates.json``, idle).
_CALIBRATION_N = 384
_CALIBRATION_REPEATS = 20
_CALIBRATION_ROUNDS = 15
REFERENCE_CALIBRATION_S = 0.0137
#: The train split a typical fit time is for (the embedded synthetic lab's); the fit of an
#: estimator without training profiles is taken to grow in proportion to its train split.
REFERENCE_TRAIN_PAIRS = 24_950


def expected_fit_s(estimator: Estimator, train_pairs: int | None) -> tuple[float | None, str]:
    """Expected seconds of ``estimator``'s fit on ``train_pairs`` pairs here, and the basis of the figure."""
    measured = _read_rates(estimator.name).get("fit", {}).get(_profile(estimator))
    if isinstance(measured, dict) and isinstance(measured.get("fit_s"), (int, float)):
        fit_s = float(measured["fit_s"])  # the shortest fit recorded (see record_fit)
        pairs = measured.get("train_pairs")
        if train_pairs and isinstance(pairs, int) and pairs > 0 and _per_pair(estimator):
            fit_s *= train_pairs / pairs
        return fit_s, "measured here"
    typical = estimator.typical_fit_s(_profile(estimator))
    if typical is None:
        return None, "unknown"
    if train_pairs and _per_pair(estimator):
        typical *= train_pairs / REFERENCE_TRAIN_PAIRS
    return typical * machine_speed(), "typical × machine"


def _profile(estimator: Estimator) -> str:
    """The training profile an estimator's rates are kept under ("-" for one without profiles)."""
    profile = estimator.resolved_config().get("profile")
    return str(profile) if profile is not None else "-"


def _per_pair(estimator: Estimator) -> bool:
    """Whether a fit's time grows with the train split (not for profiles that draw a fixed number per epoch)."""
    return "profile" not in estimator.resolved_config()


def record_fit(estimator: Estimator, fit_s: float, train_pairs: int | None) -> None:
    """Keep the time of a fit that ran (a cache miss) for the next forecast on this machine.

    The shortest fit per profile is kept: the first training of a family of estimators also
    builds what the later ones share (a train-split store, a pretrained network), which the
    next forecast's fit will most likely find in the cache.
    """
    def update(rates: dict[str, Any]) -> None:
        fits = rates.setdefault("fit", {})
        before = fits.get(_profile(estimator))
        if isinstance(before, dict) and isinstance(before.get("fit_s"), (int, float)) and before["fit_s"] <= fit_s \
                and before.get("train_pairs") == train_pairs:
            return
        fits[_profile(estimator)] = {"fit_s": fit_s, "train_pairs": train_pairs, "at": time.time()}
    _update_rates(estimator.name, update)


def record_estimate(estimator_name: str, pairs: int, wall_s: float) -> None:
    """Keep an estimate step's seconds per pair for the next forecast on this machine."""
    if pairs <= 0 or wall_s <= 0:
        return

    def update(rates: dict[str, Any]) -> None:
        rates["estimate_s_per_pair"] = wall_s / pairs
    _update_rates(estimator_name, update)


@lru_cache(maxsize=1)
def machine_speed() -> float:
    """This machine's time for a fixed float32 matrix product against the reference's (>1: slower).

    On one thread: a core's speed, which a busy machine's other jobs distort far less than they
    do a thread pool that spins for cores it cannot get (20× at two threads beside a training).
    """
    import torch

    a = torch.rand(_CALIBRATION_N, _CALIBRATION_N, generator=torch.Generator().manual_seed(0))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for _ in range(_CALIBRATION_REPEATS):  # warm-up: the first products pay for setting up
            torch.mm(a, a)
        best = math.inf
        for _ in range(_CALIBRATION_ROUNDS):
            t0 = time.perf_counter()
            for _ in range(_CALIBRATION_REPEATS):
                torch.mm(a, a)
            best = min(best, time.perf_counter() - t0)
    finally:
        torch.set_num_threads(threads)
    return best / REFERENCE_CALIBRATION_S


def _machine_folder() -> Path:
    """This machine's folder of rates: rates measured elsewhere (a shared cache) do not apply here."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", f"{cpu_model() or 'cpu'}-{os.cpu_count()}").strip("-")
    return cache.cache_root() / RATES_KIND / name


def _read_rates(estimator_name: str) -> dict[str, Any]:
    path = _machine_folder() / f"{estimator_name}.json"
    try:
        rates = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return rates if isinstance(rates, dict) else {}


def _update_rates(estimator_name: str, update: Callable[[dict[str, Any]], None]) -> None:
    """Read, change and write one estimator's rates; a cache that cannot be written is passed over."""
    try:
        folder = _machine_folder()
        folder.mkdir(parents=True, exist_ok=True)
        rates = _read_rates(estimator_name)
        update(rates)
        files.atomic_write_json(folder / f"{estimator_name}.json", rates)
    except OSError:
        pass


def estimate_s_per_pair(estimator_name: str) -> float | None:
    """Seconds per test pair of ``estimator_name``'s last estimate step here (None: never measured)."""
    value = _read_rates(estimator_name).get("estimate_s_per_pair")
    return float(value) if isinstance(value, (int, float)) else None


def expected_estimate_s_per_pair(estimator: Estimator) -> tuple[float | None, str]:
    """Expected seconds per test pair of ``estimator``'s estimate step here, and the basis of the figure."""
    measured = estimate_s_per_pair(estimator.name)
    if measured is not None:
        return measured, "measured here"
    typical = estimator.typical_estimate_s_per_pair()
    if typical is None:
        return None, "unknown"
    return typical * machine_speed(), "typical × machine"
