"""What a GoPro file says about its lens: lens mode, stabilisation, model, for the lens-profile lookup.

GoPro writes its settings as GPMF text tags in the telemetry's first payload (HERO6 and later):
``VFOV`` (lens mode: W wide, M medium, N narrow, L linear, S SuperView, X Max, H HyperView),
``EISA`` (stabilisation applied: ``N``, ``Y``, or the HyperSmooth level such as ``HS HLevel``),
``EISE`` (stabilisation enabled), ``MINF`` (model), ``ZFOV`` (diagonal field of view, degrees).
A HERO5 keeps them in the ``SETT`` box of the MP4's ``udta`` instead: byte 5 is stabilisation
(0x00 or 0x02 off, 0x10 on), byte 7 the lens mode (0x00/0x40 wide, 0x41 medium, 0x42 narrow,
0x44 linear, 0x63 SuperView), as telemetry-parser reads them (its ``src/gopro/mod.rs``).
"""

from __future__ import annotations

from pathlib import Path

from hmbench.errors import HmbenchError
from hmbench_datasets.gopro import gpmf
from hmbench_datasets.lens.database import CameraQuery
from hmbench_datasets.recording import mp4

#: ``VFOV`` letter -> lens mode (``lens.database.LENS_MODES``).
VFOV_MODES = {"W": "wide", "M": "medium", "N": "narrow", "L": "linear", "S": "superview", "X": "max",
              "H": "hyperview"}
_TEXT_KEYS = {"VFOV", "EISA", "EISE", "MINF", "PRJT"}
_SETT_STAB = {0x00: "N", 0x02: "N", 0x10: "Y"}
_SETT_LENS = {0x00: "W", 0x40: "W", 0x41: "M", 0x42: "N", 0x44: "L", 0x63: "S"}


def read_settings(path: Path, payloads: int = 2) -> dict[str, str | float]:
    """The settings tags of a GoPro file (``VFOV``, ``EISA``, ``EISE``, ``MINF``, ``PRJT``, ``ZFOV``).

    Reads the first ``payloads`` telemetry payloads and, for what they lack, the HERO5's
    ``SETT`` box. An unreadable or damaged file gives what could be read (possibly nothing).
    """
    found: dict[str, str | float] = {}
    try:
        tracks = mp4.read_tracks(path)
        meta = next((t for t in tracks if t.sample_format == "gpmd"), None)
        if meta is not None:
            for _, payload in mp4.read_samples(path, meta, range(min(payloads, meta.n))):
                try:
                    _walk(gpmf.parse(payload), found)
                except gpmf.GPMFError:
                    continue
        sett = mp4.read_udta(path).get("SETT", b"")
    except (HmbenchError, OSError):
        return found
    if len(sett) > 7:
        found.setdefault("EISA", _SETT_STAB.get(sett[5], ""))
        found.setdefault("VFOV", _SETT_LENS.get(sett[7], ""))
    return {k: v for k, v in found.items() if v != ""}


def _walk(entries: list[gpmf.Entry], found: dict[str, str | float]) -> None:
    for e in entries:
        if e.nested:
            _walk(e.children, found)
        elif e.key in _TEXT_KEYS and e.type == "c":
            found.setdefault(e.key, e.text())
        elif e.key == "ZFOV" and e.type in gpmf.NUMERIC:
            try:
                found.setdefault("ZFOV", float(e.values().ravel()[0]))
            except (ValueError, IndexError):
                pass


def stabilisation(settings: dict[str, str | float]) -> str | None:
    """``"on"``, ``"off"`` or None from ``EISA`` (else ``EISE``)."""
    value = str(settings.get("EISA") or settings.get("EISE") or "").strip().upper()
    if value in ("", "N/A"):
        return None
    return "off" if value in ("N", "NO", "OFF") else "on"


def camera_query(model: str, settings: dict[str, str | float], size: tuple[int, int], fps: float) -> CameraQuery | None:
    """The lens-profile query of a GoPro file, or None when the model is unknown."""
    model = str(settings.get("MINF") or model or "")
    if not model:
        return None
    mode = VFOV_MODES.get(str(settings.get("VFOV", "")).strip().upper()[:1] or "?")
    if settings.get("PRJT") == "GPMW":
        mode = "max wide"
    return CameraQuery("GoPro", model, mode, stabilisation(settings), size[0], size[1], fps)
