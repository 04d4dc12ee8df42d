"""telemetry-parser (Gyroflow's parser), imported on first use, and one file's reading of it.

The parser is an optional extra (``pip install 'hmbench[telemetry]'``; ``make setup`` installs
it). ``parse`` turns every way it can fail (an unsupported format, a file without metadata, a
panic of its Rust core) into one ``HmbenchError`` naming the file.

What it gives (telemetry-parser 0.3.0): ``Parser(path).camera`` (the brand, ``"GoPro"``),
``.model`` (``"HERO5 Black"``), ``.normalized_imu()`` (one dict per IMU sample:
``timestamp_ms`` from the first sample, ``gyro`` in deg/s in the parser's orientation) and
``.telemetry()`` (per metadata sample, groups such as ``Default``, ``Gyroscope``, ``Lens``,
``Quaternion``, each a dict of tags; unnamed tags are keyed by their four-character code as
hex, ``0x56464f56`` for GoPro's ``VFOV``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hmbench.errors import HmbenchError
from hmbench_datasets.recording.problems import fail

INSTALL = "pip install 'hmbench[telemetry]'"
_UNREADABLE = ("check that the file is a camera original that Gyroflow opens (telemetry-parser reads GoPro, "
               "Sony, Insta360, DJI, Blackmagic, RED, phone-app logs and .gcsv); re-copy it if it was cut short")


def library() -> Any:
    """The ``telemetry_parser`` module.

    Raises:
        HmbenchError: the package is not installed.
    """
    try:
        import telemetry_parser
    except ImportError as exc:
        raise HmbenchError(f"telemetry: reading camera gyros needs telemetry-parser ({exc})",
                           hint=f"{INSTALL} (or pip install telemetry-parser)") from None
    return telemetry_parser


@dataclass
class Parsed:
    """What telemetry-parser read from one file.

    Attributes:
        path: the file.
        brand, model: the camera (``Parser.camera``, ``Parser.model``; "" when unknown).
        t_s: (K,) float64 gyro sample times, seconds from the parser's first sample.
        gyro_deg_s: (K, 3) float64 in the parser's orientation.
        telemetry: the parser's ``telemetry()`` (a list of group dicts), [] when it has none.
    """

    path: Path
    brand: str
    model: str
    t_s: np.ndarray
    gyro_deg_s: np.ndarray
    telemetry: list[dict[str, Any]] = field(default_factory=list)

    def groups(self, name: str) -> list[dict[str, Any]]:
        """Every metadata sample's group ``name`` (``"Default"``, ``"Gyroscope"``, ...)."""
        return [g[name] for g in self.telemetry if isinstance(g, dict) and isinstance(g.get(name), dict)]

    def tag(self, group: str, key: str) -> Any:
        """The first value of tag ``key`` in ``group`` (a name such as ``"Orientation"``, or a hex code)."""
        return next((g[key] for g in self.groups(group) if key in g), None)


def _call(path: Path, what: str, fn: Any) -> Any:
    try:
        return fn()
    except BaseException as exc:  # pyo3 turns a Rust panic into a BaseException subclass
        if isinstance(exc, (KeyboardInterrupt, SystemExit)):
            raise
        raise fail(path, f"telemetry-parser cannot read its {what} ({type(exc).__name__}: {exc})",
                   _UNREADABLE) from None


def parse(path: Path) -> Parsed:
    """Read ``path`` with telemetry-parser.

    Raises:
        HmbenchError: the parser is missing, cannot read the file, or finds no gyro in it.
    """
    tp = library()
    if not path.is_file():
        raise fail(path, "file not found", "check the path")
    parser = _call(path, "format", lambda: tp.Parser(str(path)))
    brand, model = str(parser.camera or ""), str(parser.model or "")
    samples = _call(path, "IMU data", parser.normalized_imu)
    telemetry = _call(path, "metadata", parser.telemetry)
    rows = [(s.get("timestamp_ms"), *s["gyro"]) for s in samples
            if isinstance(s, dict) and s.get("gyro") is not None and len(s["gyro"]) == 3]
    if len(rows) < 2:
        raise fail(path, f"telemetry-parser finds {len(rows)} gyro sample(s) in this {brand or 'unknown'} file",
                   "use a recording straight from a camera that logs its gyro (see docs/telemetry.md), or "
                   "hmbench predict, which needs no gyro")
    table = np.asarray(rows, dtype=np.float64)
    groups = telemetry if isinstance(telemetry, list) else []
    return Parsed(path, brand, model, table[:, 0] * 1e-3, table[:, 1:], groups)
