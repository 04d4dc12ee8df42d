"""The text of a leaderboard's cells: numbers rounded the way every rendering shows them.

``board`` builds its columns from these (and re-exports them); ``leaderboard``, ``terminal``
and ``compare`` use the same, so a number reads alike wherever it appears. Errors are in
degrees per Δt; a value that is missing or not finite reads ``MISSING``.
"""

from __future__ import annotations

import math

from hmbench.results.metrics import BinError, Scores

MISSING = "–"


def fmt_wme(scores: Scores) -> str:
    """``"5.4 [4.5, 6.2]"``: the WME and its 95% interval, one decimal."""
    lo, hi = scores.wme_ci95_deg
    wme = fmt_1dp(scores.wme_deg)
    if wme != MISSING and math.isfinite(lo) and math.isfinite(hi):
        wme += f" [{lo:.1f}, {hi:.1f}]"
    return wme


def fmt_mae(mae_deg: float) -> str:
    """Two decimals below 10° per Δt: still footage is told apart in hundredths of a degree."""
    if not math.isfinite(mae_deg):
        return MISSING
    return f"{mae_deg:.2f}" if mae_deg < 10 else f"{mae_deg:.1f}"


def fmt_bin(b: BinError) -> str:
    """``"2.0 ± 1.0"``: mean ± std of a bin's absolute error; '–' for an empty bin."""
    return MISSING if b.count == 0 else f"{b.mae_deg:.1f} ± {b.std_deg:.1f}"


def fmt_1dp(value: float) -> str:
    return f"{value:.1f}" if math.isfinite(value) else MISSING


def fmt_quantity(value: float | None) -> str:
    """Three significant digits below 100, whole numbers above; '–' when unknown."""
    if value is None or not math.isfinite(value):
        return MISSING
    return f"{value:.0f}" if abs(value) >= 100 else f"{value:.3g}"


def fmt_spread(spread: tuple[float, float, float] | None, fmt: str = ".1f") -> str:
    """``"± 0.4 (9.1–10.0)"``: several seeds' standard deviation and range (``seeds.spread``); '–' for None."""
    if spread is None:
        return MISSING
    sd, lo, hi = spread
    return f"± {sd:{fmt}} ({lo:{fmt}}–{hi:{fmt}})"


def first_line(text: str | None) -> str:
    """The first line of an error, or 'no reason recorded'."""
    return text.strip().splitlines()[0] if text and text.strip() else "no reason recorded"
