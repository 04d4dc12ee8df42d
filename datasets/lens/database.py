"""hmbench's copy of Gyroflow's lens-profile database, and the profile that fits a camera's footage.

The copy is ``profiles.json.gz`` beside this module: one row per usable profile of
github:gyroflow/lens_profiles (CC0 1.0; the commit is in the file's header, ``database_info``),
made by ``python -m hmbench_datasets.lens.build_index CHECKOUT`` (``build_index``). Nothing is
downloaded at run time.

``find`` picks a profile for footage described by a ``CameraQuery`` (brand, model, lens mode,
stabilisation, size, frame rate), in this order, the same for every camera:

1. the brand and the model must match (case, spaces and punctuation ignored; the brand's
   name is dropped from the model), and the aspect ratio within 2 %;
2. the lens mode: a profile of the query's mode first; a profile that names no mode only
   when the query's mode is unknown or ``wide`` (the factory setting most profiles leave
   unnamed); a profile of another mode never;
3. stabilisation: the same state first, then profiles that do not say; a profile of the
   other state never (in-camera stabilisation crops the sensor);
4. then the nearest resolution (a profile of the footage's very size before rules 2 and 3
   rank the rest), the nearest frame rate, Gyroflow's
   official profiles, the lowest calibration error, and the file name (so the choice is
   always the same).

None of this was tuned to a clip: the rules follow how the database names its profiles.
"""

from __future__ import annotations

import gzip
import json
import math
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from hmbench_datasets.lens.profile import LensProfile, fits_aspect

INDEX = Path(__file__).with_name("profiles.json.gz")
#: The columns of an index row, in order (``build_index`` writes them).
COLUMNS = ("path", "brand", "model", "lens_model", "setting", "width", "height", "fps", "official", "rms",
           "mode", "stabilisation", "distortion", "fx", "fy", "cx", "cy", "coefficients", "readout_ms")
LENS_MODES = ("max wide", "superview", "hyperview", "medium", "narrow", "linear", "max", "wide")
ON, OFF = "on", "off"


@dataclass(frozen=True)
class CameraQuery:
    """What footage says about its camera.

    Attributes:
        brand, model: e.g. ``"GoPro"``, ``"HERO5 Black"``.
        mode: lens mode (``LENS_MODES``) or None when unknown.
        stabilisation: ``"on"``, ``"off"`` or None when unknown.
        width, height: frame size, pixels; fps: frame rate (0 when unknown).
    """

    brand: str
    model: str
    mode: str | None
    stabilisation: str | None
    width: int
    height: int
    fps: float = 0.0

    def describe(self) -> str:
        return (f"{self.brand} {self.model}, lens mode {self.mode or 'unknown'}, stabilisation "
                f"{self.stabilisation or 'unknown'}, {self.width}x{self.height}"
                + (f" at {self.fps:g} fps" if self.fps else ""))


def normalise(text: str | None) -> str:
    """Lower case, letters and digits only: how brands and models are compared."""
    return re.sub(r"[^0-9a-z]", "", (text or "").lower())


def lens_mode(*texts: str | None) -> str | None:
    """The lens mode named in ``texts`` (a profile's lens model and setting), or None."""
    joined = " ".join(t for t in texts if t).lower().replace("_", " ")
    joined = re.sub(r"max\s*wide", "max wide", joined).replace("super view", "superview")
    return next((m for m in LENS_MODES if re.search(rf"(?<![a-z]){m}(?![a-z])", joined)), None)


def profile_mode(lens_model: str, setting: str, name: str, brand: str, model: str) -> str | None:
    """A profile's lens mode: named in its lens model or setting, else in its file name less the
    brand and model (a GoPro MAX's "Max" is its model, not its Max lens mode)."""
    rest = name
    for word in (brand, model):
        rest = rest.replace(f"{word}_", " ", 1) if word else rest
    return lens_mode(lens_model, setting) or lens_mode(rest)


def stabilisation(*texts: str | None) -> str | None:
    """``"on"``, ``"off"`` or None from a profile's texts (``NO-EIS``, ``EIS-Y``, ``HS EIS``, ...)."""
    joined = " ".join(t for t in texts if t).upper().replace("_", " ")
    if re.search(r"NO[- ]?EIS|EIS[- ]N\b|STAB(ILI[SZ]ATION)? OFF", joined):
        return OFF
    if re.search(r"EIS|(?<![A-Z])HS(?![A-Z])|HYPERSMOOTH|STAB(ILI[SZ]ATION)? ON|FLOWSTATE|ROCKSTEADY", joined):
        return ON
    return None


@lru_cache(maxsize=1)
def _index() -> dict[str, Any]:
    with gzip.open(INDEX, "rt", encoding="utf-8") as f:
        return json.load(f)


def database_info() -> dict[str, Any]:
    """Where the copy came from: ``source``, ``commit``, ``date``, ``license``, counts."""
    return {k: v for k, v in _index().items() if k != "rows"}


def rows() -> list[dict[str, Any]]:
    """Every profile of the copy as a dict of ``COLUMNS``."""
    columns = _index()["columns"]
    return [dict(zip(columns, r)) for r in _index()["rows"]]


def entry_profile(row: dict[str, Any]) -> LensProfile:
    """The ``LensProfile`` of an index row."""
    K = np.array([[row["fx"], 0.0, row["cx"]], [0.0, row["fy"], row["cy"]], [0.0, 0.0, 1.0]])
    name = Path(row["path"]).stem
    fields = (("camera_brand", row["brand"]), ("camera_model", row["model"]), ("lens_model", row["lens_model"]),
              ("camera_setting", row["setting"]), ("fps", row["fps"]))
    return LensProfile(name=name, source=f"lens_profiles/{row['path']}", model=row["distortion"],
                       width=int(row["width"]), height=int(row["height"]), K=K,
                       D=np.asarray(row["coefficients"], dtype=np.float64), readout_ms=row["readout_ms"], fields=fields)


def by_name(name: str) -> LensProfile | None:
    """The database's profile whose path or file name (with or without ``.json``) is ``name``."""
    wanted = name.removesuffix(".json")
    for row in rows():
        path = row["path"].removesuffix(".json")
        if wanted in (path, Path(path).name):
            return entry_profile(row)
    return None


def candidates(query: CameraQuery) -> list[dict[str, Any]]:
    """The rows that may describe ``query``'s footage, best first (rules 1-4 of the module docstring)."""
    brand = normalise(query.brand)
    model = normalise((query.model or "").replace(query.brand or "", ""))
    ranked = []
    for row in rows():
        if normalise(row["brand"]) != brand or normalise(row["model"].replace(row["brand"], "")) != model:
            continue
        if not fits_aspect(row["width"], row["height"], query.width, query.height):
            continue
        mode_rank = _mode_rank(query.mode, row["mode"])
        stab_rank = _stab_rank(query.stabilisation, row["stabilisation"])
        if mode_rank is None or stab_rank is None:
            continue
        size = 0.0 if (row["width"], row["height"]) == (query.width, query.height) else \
            round(abs(math.log(row["width"] / query.width)), 3)
        fps_known = query.fps > 0 and row["fps"] and row["fps"] > 0
        fps = round(abs(math.log(row["fps"] / query.fps)), 3) if fps_known else 9.0
        rank = (size > 0, mode_rank, stab_rank, size, fps, not row["official"], row["rms"] or 9.0, row["path"])
        ranked.append((rank, row))
    return [row for _, row in sorted(ranked, key=lambda item: item[0])]


def _mode_rank(wanted: str | None, have: str | None) -> int | None:
    if wanted is None:
        return 0 if have is None else 1
    if have == wanted:
        return 0
    return 1 if have is None and wanted == "wide" else None


def _stab_rank(wanted: str | None, have: str | None) -> int | None:
    if wanted is None or have is None:
        return 0 if wanted == have else 1
    return 0 if wanted == have else None


def find(query: CameraQuery) -> tuple[LensProfile | None, str]:
    """The best profile for ``query`` and a sentence saying why (or why there is none)."""
    found = candidates(query)
    if not found:
        return None, f"no profile in hmbench's copy of Gyroflow's database fits {query.describe()}"
    row = found[0]
    size = "the same size" if (row["width"], row["height"]) == (query.width, query.height) else \
        f"calibrated at {row['width']}x{row['height']}, scaled to {query.width}x{query.height}"
    return entry_profile(row), (f"{row['path']}: the best of {len(found)} fitting profiles for {query.describe()} "
                                f"({size}; lens mode {row['mode'] or 'not named'}, stabilisation "
                                f"{row['stabilisation'] or 'not named'})")
