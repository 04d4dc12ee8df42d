"""Every registered estimator's ``estimate_batch``, timed through ``runner.evaluate``, and dataset generation.

The pairs: the first 64 test pairs of the built-in ``synthetic`` dataset at the paper's
protocol (128x128, Δt = 5 frames); trainable estimators are fitted first on its first 64
train pairs, except learned networks, which are timed untrained (see ``_make_ready``). Where the synthetic dataset cannot be opened (it is optional to these tests),
the rotating textured pairs of ``tests.helpers_images`` stand in, with a warning, and
``extra_info["pairs"]`` says which set was timed.

``make bench`` times each over a few rounds and stores pairs/s in ``extra_info``; with
``--benchmark-disable`` (``make test``) each runs once, as a correctness check.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest

from hmbench import plugins
from hmbench.engine import runner
from hmbench.pair import Pair
from hmbench.protocol import Protocol
from tests.helpers_images import random_pairs

N_PAIRS = 64
BATCH = 64
PROTOCOL = Protocol()  # the paper's: 128x128, Δt = 5 frames
ROUNDS = 5


def _synthetic(warn: bool = True) -> Any:
    """The built-in synthetic dataset (default configuration), or None when it cannot be opened."""
    try:
        return plugins.dataset_registry().get("synthetic").load()(None)
    except Exception as exc:  # noqa: BLE001 - any failure means: use the stand-in pairs
        if warn:
            warnings.warn(f"synthetic dataset unavailable ({type(exc).__name__}: {exc}); "
                          "timing tests.helpers_images pairs instead", stacklevel=2)
        return None


@pytest.fixture(scope="module")
def pair_sets() -> dict[str, Any]:
    """``test`` and ``train``: 64 labelled pairs each; ``source`` and ``provides`` describe them."""
    dataset = _synthetic()
    if dataset is not None:
        return {"test": list(dataset.pairs("test", PROTOCOL, N_PAIRS)),
                "train": list(dataset.pairs("train", PROTOCOL, N_PAIRS)),
                "source": f"synthetic (fingerprint {dataset.fingerprint()}), first {N_PAIRS}",
                "provides": frozenset(dataset.provides)}
    return {"test": random_pairs(N_PAIRS, max_deg_per_dt=15.0, seed=21),
            "train": random_pairs(N_PAIRS, max_deg_per_dt=15.0, seed=22),
            "source": f"tests.helpers_images.random_pairs, {N_PAIRS}",
            "provides": frozenset({"camera", "angular_velocity"})}


def _make_ready(estimator: Any, train: list[Pair]) -> str:
    """Fit a trainable estimator so it can answer; returns how, for ``extra_info["fit"]``.

    A learned network (an estimator with ``build_model()`` and ``scale_deg_per_dt``, as the
    VGG estimators have) gets a freshly initialised network of its configured profile
    instead: training one takes minutes on two cores, and its inference time does not
    depend on the weights.
    """
    if not estimator.trainable:
        return "none"
    build = getattr(estimator, "build_model", None)
    if callable(build) and hasattr(estimator, "scale_deg_per_dt"):
        import torch

        torch.manual_seed(0)
        estimator.model = build().eval()
        estimator.scale_deg_per_dt = 50.0
        return "untrained network (inference cost only)"
    estimator.fit(iter(train))
    return f"fitted on {len(train)} train pairs"


def _estimator_names() -> list[str]:
    registry = plugins.estimator_registry()
    return [n for n in registry.names() if n not in registry.collisions]


@pytest.mark.parametrize("name", _estimator_names())
def test_bench_estimate_batch(benchmark, name: str, pair_sets: dict[str, Any]) -> None:
    estimator = plugins.estimator_registry().get(name).load()()
    missing = set(estimator.needs) - pair_sets["provides"]
    if missing:
        pytest.skip(f"{name} needs {', '.join(sorted(missing))}, which the benchmark pairs do not provide")
    fit = _make_ready(estimator, pair_sets["train"])
    pairs: list[Pair] = pair_sets["test"]
    ev = benchmark.pedantic(runner.evaluate, args=(estimator, pairs, BATCH), rounds=ROUNDS, warmup_rounds=1,
                            iterations=1)
    assert ev.n == len(pairs) == N_PAIRS
    assert ev.prediction_deg_s.shape == (N_PAIRS,)
    finite = ev.prediction_deg_s[np.isfinite(ev.prediction_deg_s)]
    assert np.all(finite >= 0.0)
    benchmark.extra_info["pairs"] = pair_sets["source"]
    benchmark.extra_info["fit"] = fit
    benchmark.extra_info["coverage"] = round(float(finite.size / N_PAIRS), 3)
    if benchmark.enabled:
        benchmark.extra_info["pairs_per_s"] = round(N_PAIRS / benchmark.stats.stats.min, 1)
        benchmark.extra_info["pairs_per_s_mean"] = round(N_PAIRS / benchmark.stats.stats.mean, 1)


def test_bench_synthetic_generation(benchmark) -> None:
    """Rendering the first 64 test pairs of the default synthetic dataset (no frame cache)."""
    dataset = _synthetic(warn=False)
    if dataset is None:
        pytest.skip("the synthetic dataset cannot be opened")

    def generate() -> list[Pair]:
        return list(dataset.pairs("test", PROTOCOL, N_PAIRS))

    pairs = benchmark.pedantic(generate, rounds=3, warmup_rounds=0, iterations=1)
    assert len(pairs) == N_PAIRS
    assert pairs[0].first.shape == (PROTOCOL.height, PROTOCOL.width, 3) and pairs[0].first.dtype == np.uint8
    assert all(p.truth is not None and np.isfinite(p.truth) for p in pairs)
    if benchmark.enabled:
        benchmark.extra_info["pairs_per_s"] = round(N_PAIRS / benchmark.stats.stats.min, 1)
