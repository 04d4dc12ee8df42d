"""``recording.json``: what a recording directory holds, parsed and checked.

A manifest names exactly one picture source (``video``, or ``frames`` with a ``frames.csv``
of times) and at least one sensor (``gyro`` or ``orientation``), with optional camera
intrinsics, clock offset and split. Paths are relative to the manifest's directory.
"""

from __future__ import annotations

import difflib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hmbench.pair import Camera
from hmbench_datasets.recording.problems import fail, warn
from hmbench_datasets.recording.rotations import parse_axes

MANIFEST = "recording.json"
KEYS = ("video", "frames", "gyro", "orientation", "camera", "time_offset_s", "split", "truth_source", "name")
SPLITS = ("train", "test")


@dataclass
class SensorSpec:
    """A sensor file and how to read it.

    Attributes:
        file: the CSV path.
        axes: (3, 3) ``v_camera = axes @ v_sensor`` (manifest ``"axes"``, default identity).
        max_gap_s: steps longer than this are gaps (default: five median sample intervals).
    """

    file: Path
    axes: np.ndarray
    max_gap_s: float | None = None


@dataclass
class Manifest:
    """A parsed ``recording.json``; see the module docstring and docs/recordings.md for the keys."""

    path: Path
    name: str
    video: Path | None = None
    frames_dir: Path | None = None
    frames_times: Path | None = None
    gyro: SensorSpec | None = None
    orientation: SensorSpec | None = None
    camera: Camera | None = None
    camera_kind: str | None = None  # "given" or "fitted" (see camera_kind)
    time_offset_s: float = 0.0
    split: str | None = None
    truth_source: str | None = None
    raw: dict[str, Any] = field(default_factory=dict)

    @property
    def root(self) -> Path:
        return self.path.parent


#: The ``source`` of a camera.json that ``hmbench sync --fit-camera`` wrote starts with this.
FITTED_SOURCE = "fitted from the gyro by hmbench sync --fit-camera"


def camera_kind(value: Any, root: Path) -> str:
    """How a manifest's ``camera`` value (an object, or a JSON file's name in ``root``) was made:
    ``"fitted"`` (by ``hmbench sync --fit-camera``, its ``source`` says so) or ``"given"``."""
    if isinstance(value, str):
        try:
            value = json.loads((root / value).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return "given"
    source = value.get("source") if isinstance(value, dict) else None
    return "fitted" if isinstance(source, str) and source.startswith(FITTED_SOURCE) else "given"


def read_camera(value: Any, where: Path, root: Path) -> Camera:
    """Intrinsics from a manifest's ``camera`` value: an object, or the name of a JSON file holding one.

    The object has ``width``, ``height`` (pixels the intrinsics refer to) and either
    ``fx, fy, cx, cy`` or ``hfov_deg`` (a centred camera with square pixels).
    """
    if isinstance(value, str):
        cam_path = root / value
        value = _read_json(cam_path, f'"camera" in {where}')
        where = cam_path
    if not isinstance(value, dict):
        raise fail(where, '"camera" must be an object with width, height, fx, fy, cx, cy',
                   'e.g. "camera": {"width": 800, "height": 600, "fx": 573.9, "fy": 575.0, "cx": 406.0, "cy": 309.0}')
    try:
        width, height = int(value["width"]), int(value["height"])
        if "fx" in value:
            fy = value["fy"] if "fy" in value else value["fx"]
            cam = Camera(fx=float(value["fx"]), fy=float(fy), cx=float(value["cx"]),
                         cy=float(value["cy"]), width=width, height=height)
        else:
            cam = Camera.from_fov(width, height, float(value["hfov_deg"]))
    except KeyError as exc:
        raise fail(where, f'"camera" lacks {exc.args[0]!r}',
                   "give width, height and fx, fy, cx, cy in pixels (or hfov_deg)") from None
    except (TypeError, ValueError) as exc:
        raise fail(where, f'"camera" is invalid: {exc}', "use positive numbers in pixels") from None
    return cam


def _read_json(path: Path, named_by: str) -> Any:
    if not path.is_file():
        raise fail(path, "file not found", f"create it, or correct {named_by}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise fail(path, f"cannot be read ({exc})", "check the file") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise fail(path, f"is not valid JSON ({exc.msg}, column {exc.colno})", "fix the JSON syntax",
                   line=exc.lineno) from None


def _file(root: Path, value: Any, key: str, where: Path) -> Path:
    if not isinstance(value, str) or not value:
        raise fail(where, f'"{key}" must be a file name (a string)', f'e.g. "{key}": "{key.split(".")[0]}.csv"')
    return root / value


def _sensor(raw: Any, key: str, where: Path) -> SensorSpec:
    if isinstance(raw, str):
        raw = {"file": raw}
    if not isinstance(raw, dict) or "file" not in raw:
        raise fail(where, f'"{key}" must name its CSV file', f'e.g. "{key}": {{"file": "{key}.csv"}}')
    gap = raw.get("max_gap_s")
    if gap is not None and not (isinstance(gap, (int, float)) and gap > 0):
        raise fail(where, f'"{key}.max_gap_s" must be a positive number of seconds', "or leave it out")
    return SensorSpec(file=_file(where.parent, raw["file"], f"{key}.file", where),
                      axes=parse_axes(raw.get("axes"), f'{where} "{key}.axes"'), max_gap_s=gap)


def load_manifest(path: str | Path, name: str | None = None) -> Manifest:
    """Parse and check ``recording.json`` (or the directory holding it).

    Raises:
        HmbenchError: missing or malformed manifest, or a combination of keys that cannot work.
    """
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST
    raw = _read_json(path, "the recording path")
    if not isinstance(raw, dict):
        raise fail(path, "must hold a JSON object", 'e.g. {"video": "video.mp4", "gyro": {"file": "gyro.csv"}}')
    for key in raw:
        if key not in KEYS:
            close = difflib.get_close_matches(key, KEYS, n=1, cutoff=0.75)
            if close:
                warn(path, f'unknown key "{key}" ignored', f'did you mean "{close[0]}"?')
    root = path.parent
    m = Manifest(path=path, name=name or str(raw.get("name") or root.name), raw=raw)
    if ("video" in raw) == ("frames" in raw):
        raise fail(path, 'needs exactly one of "video" and "frames"' + (", found both" if "video" in raw else ""),
                   'e.g. "video": "video.mp4", or "frames": {"dir": "frames", "times": "frames.csv"}')
    if "video" in raw:
        m.video = _file(root, raw["video"], "video", path)
    else:
        fr = raw["frames"]
        if not isinstance(fr, dict) or "times" not in fr:
            raise fail(path, '"frames" must name the image folder and its times file',
                       '"frames": {"dir": "frames", "times": "frames.csv"}')
        m.frames_times = _file(root, fr["times"], "frames.times", path)
        m.frames_dir = root / str(fr.get("dir", "."))
    if "gyro" not in raw and "orientation" not in raw:
        raise fail(path, 'names no sensor: ground truth needs "gyro" or "orientation"',
                   '"gyro": {"file": "gyro.csv"} (t_s,wx_rad_s,wy_rad_s,wz_rad_s) or '
                   '"orientation": {"file": "orientation.csv"} (t_s,qw,qx,qy,qz)')
    if "gyro" in raw:
        m.gyro = _sensor(raw["gyro"], "gyro", path)
    if "orientation" in raw:
        m.orientation = _sensor(raw["orientation"], "orientation", path)
    camera_value = raw["camera"] if "camera" in raw else "camera.json" if (root / "camera.json").is_file() else None
    if camera_value is not None:
        m.camera = read_camera(camera_value, path, root)
        m.camera_kind = camera_kind(camera_value, root)
    offset = raw.get("time_offset_s", 0.0)
    if not isinstance(offset, (int, float)) or isinstance(offset, bool) or not np.isfinite(offset):
        raise fail(path, '"time_offset_s" must be a number of seconds',
                   "t_video = t_sensor - time_offset_s; use 0 if in sync")
    m.time_offset_s = float(offset)
    split = raw.get("split")
    if split is not None and split not in SPLITS:
        raise fail(path, f'"split" is {split!r}', 'use "train" or "test" (or leave it out: test)')
    m.split = split
    source = raw.get("truth_source")
    if source is not None and (source not in ("gyro", "orientation") or source not in raw):
        raise fail(path, f'"truth_source" is {source!r}',
                   'use "gyro" or "orientation", naming a sensor the manifest has')
    m.truth_source = source
    return m


def update_manifest(path: str | Path, **values: Any) -> None:
    """Set keys of a ``recording.json`` in place, keeping the others and their order (atomic write)."""
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST
    raw = _read_json(path, "the recording path")
    raw.update(values)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(raw, indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)
