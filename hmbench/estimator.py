"""The Estimator base class: the one interface every head-speed method implements."""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from hmbench.pair import Pair


class Estimator:
    """Estimates angular head speed (deg/s) from a pair of frames.

    Subclasses set ``name`` and implement ``estimate`` (or ``estimate_batch`` for speed).
    Trainable estimators also implement ``fit`` and ``state``/``set_state`` so the runner
    can cache what was learned.

    Attributes:
        name: registry name, lower-case with dashes (``"linreg"``).
        version: bump when a change alters predictions; part of the fitted-state cache key.
        needs: what a dataset must provide, e.g. ``{"camera"}``. The runner skips an
            estimator whose needs a dataset cannot meet, and says so.
        device: ``"cpu"`` or ``"cuda"``; set by the runner from ``--device`` before ``fit``.
    """

    name: ClassVar[str] = ""
    version: ClassVar[str] = "1"
    needs: ClassVar[frozenset[str] | set[str]] = frozenset()

    def __init__(self, **config: Any) -> None:
        self.config: dict[str, Any] = dict(config)
        self.device: str = "cpu"

    @property
    def trainable(self) -> bool:
        """True when the subclass overrides ``fit``."""
        return type(self).fit is not Estimator.fit

    def fit(self, train_pairs: Iterable[Pair]) -> None:
        """Learn from the train split; pairs carry ``truth``. Streams: iterate once."""

    def prepare_fit(self, reporter: Any, dataset_label: str, train_key: str | None = None) -> None:
        """Called by the runner just before ``fit`` (optional; the default does nothing).

        Args:
            reporter: the run's ``runner.Reporter``, to show training progress through
                (``job_started``, ``advance``, ``message``).
            dataset_label: the dataset trained on, for messages.
            train_key: a cache key of the train split (dataset fingerprint, protocol,
                limit), for data derived from it that several estimators can share.
        """

    def estimate(self, pair: Pair) -> float:
        """Angular head speed in deg/s for one pair (no truth attached); NaN if unknown."""
        raise NotImplementedError(f"estimator {self.name!r} implements neither estimate() nor estimate_batch()")

    def estimate_batch(self, pairs: Sequence[Pair]) -> np.ndarray:
        """(B,) float64 deg/s for B pairs; NaN where the estimator cannot answer."""
        return np.array([self.estimate(p) for p in pairs], dtype=np.float64)

    @property
    def gives_direction(self) -> bool:
        """True when the subclass overrides ``estimate_angular_velocity_batch``."""
        return type(self).estimate_angular_velocity_batch is not Estimator.estimate_angular_velocity_batch

    def estimate_angular_velocity_batch(self, pairs: Sequence[Pair]) -> np.ndarray:
        """(B, 3) float64 rad/s, camera frame (see ``Pair.angular_velocity``); NaN rows if unknown.

        Optional. Estimators that recover the direction of head motion override this; the
        runner then calls it instead of ``estimate_batch`` and takes the speed as its norm.
        """
        raise NotImplementedError(f"estimator {self.name!r} does not estimate the direction of rotation")

    def state(self) -> dict[str, Any]:
        """JSON-serialisable fitted state, for the cache. Trainable estimators override."""
        return {}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore what ``state()`` returned."""

    def save_fitted(self, directory: Path) -> None:
        """Write the fitted state into an empty ``directory`` (default: ``state.json``).

        Estimators whose state is not JSON (network weights) override this and
        ``load_fitted``; the runner makes the directory appear atomically in the cache.
        """
        (directory / "state.json").write_text(json.dumps(self.state(), sort_keys=True))

    def load_fitted(self, directory: Path) -> None:
        """Restore what ``save_fitted`` wrote."""
        self.set_state(json.loads((directory / "state.json").read_text()))

    def describe(self) -> dict[str, Any]:
        """What identifies this estimator's predictions: recorded in run.json and cache keys."""
        return {"name": self.name, "version": self.version, "config": self.config}
