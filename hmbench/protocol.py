"""The evaluation protocol: which frames form a pair, at what resolution, scored in which bins."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np


def _paper_bins() -> tuple[float, ...]:
    return tuple(float(v) for v in range(0, 55, 5))


@dataclass(frozen=True)
class Protocol:
    """What every estimator sees and how it is scored. Defaults are the paper's (Sec. 4).

    Attributes:
        frame_step: frames between the two frames of a pair (the paper: 5, ~0.17 s at 30 fps).
        width, height: frames are resized to this before estimators see them; intrinsics
            are rescaled with them.
        bin_edges_deg: ground-truth bin edges in degrees per ``Δt``. Errors are averaged over
            the bins between the first and last edge ("weighted mean error"); pairs at or
            above the last edge fall in an overflow bin that is reported, not averaged.
        pair_stride: frames between the first frames of consecutive pairs (1: every frame
            starts a pair, as in the paper's dense sampling).
    """

    frame_step: int = 5
    width: int = 128
    height: int = 128
    bin_edges_deg: tuple[float, ...] = field(default_factory=_paper_bins)
    pair_stride: int = 1

    def __post_init__(self) -> None:
        if self.frame_step < 1:
            raise ValueError(f"frame_step must be >= 1, got {self.frame_step}")
        if self.width < 8 or self.height < 8:
            raise ValueError(f"resolution must be at least 8x8, got {self.width}x{self.height}")
        edges = np.asarray(self.bin_edges_deg, dtype=float)
        if edges.size < 2 or np.any(np.diff(edges) <= 0):
            raise ValueError(f"bin_edges_deg must be increasing with at least two edges, got {self.bin_edges_deg}")
        if self.pair_stride < 1:
            raise ValueError(f"pair_stride must be >= 1, got {self.pair_stride}")

    @property
    def resolution(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return (self.width, self.height)

    def bin_labels(self) -> list[str]:
        """Column labels such as ``0-5``, then ``>=50`` for the overflow bin."""
        edges = self.bin_edges_deg
        labels = [f"{_fmt(lo)}-{_fmt(hi)}" for lo, hi in zip(edges[:-1], edges[1:])]
        return labels + [f">={_fmt(edges[-1])}"]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["bin_edges_deg"] = list(self.bin_edges_deg)
        d["units"] = "degrees per Δt (frame_step frames) for bins and errors; deg/s for predictions"
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Protocol:
        return cls(
            frame_step=int(d["frame_step"]),
            width=int(d["width"]),
            height=int(d["height"]),
            bin_edges_deg=tuple(float(v) for v in d["bin_edges_deg"]),
            pair_stride=int(d.get("pair_stride", 1)),
        )


PAPER = Protocol()
PAPER_CITATION = ("S. Tsutsui, S. Bambach, D. Crandall and C. Yu, *Estimating Head Motion from Egocentric "
                  "Vision*, ICMI 2018, Table 1")
PAPER_LABEL = ("reported by Tsutsui et al. 2018 on their private child-parent lab dataset; "
               "not comparable pair for pair")
#: Test pairs per ground-truth bin in the paper's Table 1 (0-5, 5-10, ..., 45-50 degrees per 5 frames).
PAPER_BIN_COUNTS = (7261, 790, 260, 131, 97, 61, 43, 38, 37, 19)


def from_command_line(frame_step: int, resolution: str) -> Protocol:
    """The protocol of ``--frame-step N --resolution WIDTHxHEIGHT``; bad values are user errors."""
    from hmbench.errors import HmbenchError

    try:
        width, height = (int(v) for v in resolution.lower().split("x"))
    except ValueError:
        raise HmbenchError(f"--resolution {resolution!r} is not WIDTHxHEIGHT",
                           hint="e.g. --resolution 128x128") from None
    try:
        return Protocol(frame_step=frame_step, width=width, height=height)
    except ValueError as exc:
        raise HmbenchError(f"invalid protocol: {exc}", hint="e.g. --frame-step 5 --resolution 128x128") from None


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"
