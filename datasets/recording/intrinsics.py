"""The camera a user names in a dataset argument, over the source's own: ``intrinsics=FILE`` or ``hfov=DEG``.

What ``hmbench predict --camera camera.json`` and ``--hfov DEG`` become (``?intrinsics=...``,
``?hfov=...``), for any source read through ``RecordingDataset``: recordings, GoPro files
and bare video. ``camera.json`` holds what a manifest's ``"camera"`` holds (see
``manifest.read_camera``); ``hfov`` is a centred camera with square pixels at the frames'
size. A ``camera.json`` beside a file, named after it or not (``camera_json_beside``), is the next
choice (``hmbench_datasets.lens.choice`` reads it, with the lens profile it may name).
"""

from __future__ import annotations

import math
from pathlib import Path

from hmbench.errors import HmbenchError
from hmbench.pair import Camera
from hmbench_datasets.recording.manifest import camera_kind, read_camera


#: Where a camera came from, for the results: ``camera_from`` (a file, or how it was made) and
#: ``intrinsics``, one of "given", "fitted" (``hmbench sync --fit-camera``) or "lens default".
Provenance = dict[str, str]


def named_camera(opts: dict[str, str], size: tuple[int, int], dataset: str) -> tuple[Camera | None, Provenance]:
    """The camera ``opts`` name (``intrinsics=FILE`` or ``hfov=DEG``), at ``size`` (width, height) px for ``hfov``.

    Returns the camera and its ``Provenance``, or (None, {}).

    Raises:
        HmbenchError: both given, a missing or malformed camera file, or an hfov outside (0, 180).
    """
    file, hfov = opts.get("intrinsics"), opts.get("hfov")
    if file is not None and hfov is not None:
        raise HmbenchError(f"{dataset}: intrinsics={file} and hfov={hfov} both name the camera",
                           hint="give one: --camera camera.json or --hfov DEG")
    if file is not None:
        return camera_file(Path(file).expanduser())
    if hfov is not None:
        hfov_deg = field_of_view_deg(hfov, 180.0, f"{dataset}: hfov", "--hfov 90")
        return Camera.from_fov(size[0], size[1], hfov_deg), {"camera_from": f"hfov {hfov_deg:g} deg",
                                                             "intrinsics": "given"}
    return None, {}


def field_of_view_deg(text: str, upper_deg: float, what: str, example: str) -> float:
    """``text`` as a field of view in degrees, in (0, ``upper_deg``).

    Raises:
        HmbenchError: not such a number; the message starts with ``what`` (e.g.
            ``"video: hfov"``), the hint shows ``example``.
    """
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value < upper_deg:
        raise HmbenchError(f"{what}={text!r} is not a field of view in degrees",
                           hint=f"give a number between 0 and {upper_deg:g}, e.g. {example}")
    return value


def camera_json_beside(path: Path) -> Path | None:
    """``<name>.camera.json`` beside a file, or ``camera.json`` beside it (inside, for a folder), if one exists."""
    folder = path if path.is_dir() else path.parent
    candidates = ([] if path.is_dir() else [path.with_suffix(".camera.json")]) + [folder / "camera.json"]
    return next((c for c in candidates if c.is_file()), None)


def camera_file(path: Path) -> tuple[Camera, Provenance]:
    """The camera of a camera.json, and whether it was given or fitted."""
    return read_camera(path.name, path, path.parent), {"camera_from": str(path),
                                                       "intrinsics": camera_kind(path.name, path.parent)}
