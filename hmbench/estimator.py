"""The Estimator base class: the one interface every head-speed method implements."""

from __future__ import annotations

import inspect
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from hmbench.option_schema import EstimatorOption, check_given, derived_options
from hmbench.pair import Pair
from hmbench.reporter import Reporter


@dataclass(frozen=True)
class PaperResult:
    """What the reference paper (``hmbench.protocol.PAPER_CITATION``) reports for a method
    on its own lab data: a reference beside hmbench's numbers, never comparable pair for pair.

    Attributes:
        method: the method's name in the paper's Table 1 (``"Linear Regression"``).
        table_row: its row in Table 1, from 1 (orders the reference table).
        per_bin_deg: ``(mean, std)`` absolute error per ground-truth bin, degrees per 5
            frames, as printed (10 bins: 0-5, ..., 45-50).
        wme_deg: the weighted mean error the paper reports.
    """

    method: str
    table_row: int
    per_bin_deg: tuple[tuple[float, float], ...]
    wme_deg: float

    def to_dict(self) -> dict[str, Any]:
        return {"method": self.method, "table_row": self.table_row,
                "per_bin_deg": [list(b) for b in self.per_bin_deg], "wme_deg": self.wme_deg}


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
        paper: what the reference paper reports for this method (``PaperResult``), for an
            estimator that re-implements one of its methods; None otherwise. The
            leaderboard's reference table is made of these.
        options: the options it takes (``EstimatorOption``: name, type, default, allowed
            values, meaning), so that ``--option NAME.KEY=VALUE`` is checked before a run
            starts; ``()`` for none. None (the default): derived from the constructor's
            keyword parameters (``declared_options``). See docs/options.md.
    """

    name: ClassVar[str] = ""
    version: ClassVar[str] = "1"
    needs: ClassVar[frozenset[str] | set[str]] = frozenset()
    paper: ClassVar[PaperResult | None] = None
    options: ClassVar[tuple[EstimatorOption, ...] | None] = None

    def __init__(self, **config: Any) -> None:
        self.config: dict[str, Any] = dict(config)
        self.device: str = "cpu"

    @classmethod
    def declared_options(cls) -> dict[str, EstimatorOption] | None:
        """The options by name: ``options`` when declared, else the constructor's keyword
        parameters (names only); None when neither says (a constructor taking ``**kwargs``),
        so that given options cannot be checked and are passed as they are."""
        if cls.options is not None:
            return {option.name: option for option in cls.options}
        return derived_options(cls)

    @classmethod
    def resolve_options(cls, given: dict[str, Any]) -> dict[str, Any]:
        """Every declared option: ``given`` checked and converted (``option_schema.check_given``),
        the defaults for the rest. For a constructor that takes its options as ``**config``.

        Raises:
            HmbenchError: an undeclared option (with the closest name), or a value not allowed.
        """
        declared = cls.declared_options() or {}
        return {**{k: o.default for k, o in declared.items()}, **check_given(cls.name, declared, given)}

    @property
    def trainable(self) -> bool:
        """True when the subclass overrides ``fit``."""
        return type(self).fit is not Estimator.fit

    def fit(self, train_pairs: Iterable[Pair]) -> None:
        """Learn from the train split; pairs carry ``truth``. Streams: iterate once."""

    def prepare_fit(self, reporter: Reporter, dataset_label: str, train_key: str | None = None) -> None:
        """Called by the runner just before ``fit`` (optional; the default does nothing).

        Args:
            reporter: the run's ``hmbench.reporter.Reporter``, to show training progress through
                (``job_started``, ``advance``, ``message``).
            dataset_label: the dataset trained on, for messages.
            train_key: a cache key of the train split (dataset fingerprint, protocol,
                limit), for data derived from it that several estimators can share.
        """

    def typical_fit_s(self, profile: str) -> float | None:
        """Seconds ``fit`` takes with this configuration on hmbench's reference machine (optional).

        Only for the cost notice before the first training on a machine (``hmbench run``,
        ``--dry-run``; ``hmbench.engine.rates`` scales it to this machine's speed); once a fit
        ran here, its measured time is used instead. ``profile``: the training profile
        (``"-"`` for an estimator without profiles, whose figure is for the embedded synthetic
        lab's 24,950 train pairs and is scaled to the train split's size). None (the default):
        unknown.
        """
        return None

    def typical_estimate_s_per_pair(self) -> float | None:
        """Seconds per test pair of ``estimate_batch`` on hmbench's reference machine (optional).

        Like ``typical_fit_s``: only until this machine has measured its own. None: unknown.
        """
        return None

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
        """What identifies this estimator's predictions: recorded in run.json and cache keys.

        ``config`` holds the options it was given, not the defaults, so that a default that
        changes with a new ``version`` does not also change every cache key twice.
        """
        return {"name": self.name, "version": self.version, "config": self.config}

    def resolved_config(self) -> dict[str, Any]:
        """Every option with the defaults applied: what run.json records beside ``describe()``.

        The default reads the declared ``options``' defaults, or else those of the
        constructor's keyword parameters; estimators that keep their defaults elsewhere
        override it.
        """
        if type(self).options is not None:
            return {**{option.name: option.default for option in type(self).options or ()}, **self.config}
        try:
            params = list(inspect.signature(type(self).__init__).parameters.values())
        except (TypeError, ValueError):
            params = []
        defaults = {p.name: p.default for p in params
                    if p.default is not inspect.Parameter.empty and p.kind is not p.VAR_KEYWORD}
        return {**defaults, **self.config}
