"""The built-in estimators' times on hmbench's reference machine, for a first run's forecast.

``reference_rates.json`` holds each built-in estimator's seconds per test pair and, for the
learned ones, the seconds of each fit by training profile, as a cold ``make run`` measured
them on the reference machine (its CPU and ``hmbench.engine.rates.REFERENCE_CALIBRATION_S``
are in the file). A fit's figure is what it took in that run's order, so work that several
fits share (the train-split store, the FlowNetS pretraining) is counted once, against the
first fit that needed it: the figures add up for a whole run and read low for one network
alone. Once a machine has measured its own rates, ``hmbench.engine.rates`` uses those.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar

REFERENCE_FILE = Path(__file__).with_name("reference_rates.json")


@lru_cache(maxsize=1)
def reference_rates() -> dict[str, Any]:
    """The file's ``estimators`` table: name -> {"estimate_s_per_pair": s, "fit_s": {profile: s}}."""
    table = json.loads(REFERENCE_FILE.read_text(encoding="utf-8")).get("estimators", {})
    return table if isinstance(table, dict) else {}


class ReferenceRates:
    """Mixin of the built-in estimators: ``typical_fit_s`` and ``typical_estimate_s_per_pair``
    from ``reference_rates.json`` (None where it has no figure)."""

    name: ClassVar[str]

    def typical_fit_s(self, profile: str) -> float | None:
        value = reference_rates().get(self.name, {}).get("fit_s", {}).get(profile)
        return float(value) if isinstance(value, (int, float)) else None

    def typical_estimate_s_per_pair(self) -> float | None:
        value = reference_rates().get(self.name, {}).get("estimate_s_per_pair")
        return float(value) if isinstance(value, (int, float)) else None
