"""The camera a user names in a dataset argument, over the source's own: ``intrinsics=FILE`` or ``hfov=DEG``.

What ``hmbench predict --camera camera.json`` and ``--hfov DEG`` become (``?intrinsics=...``,
``?hfov=...``), for any source read through ``RecordingDataset``: recordings, GoPro files
and bare video. ``camera.json`` holds what a manifest's ``"camera"`` holds (see
``manifest.read_camera``); ``hfov`` is a centred camera with square pixels at the frames'
size. A ``camera.json`` beside a file, named after it or not (``camera_json_beside``), is the next
choice (``hmbench_datasets.lens.choice`` reads it, with the lens profile it may name).

Whatever its source, a camera must fit the frames (``camera_at_frames``): intrinsics for
another size with the frames' aspect ratio are rescaled to them (and the user told so);
intrinsics for another aspect ratio are an error, since no rescaling makes them right.
"""

from __future__ import annotations

import math
from pathlib import Path

from hmbench.errors import HmbenchError
from hmbench.pair import Camera
from hmbench_datasets.recording.manifest import camera_kind, read_camera
from hmbench_datasets.recording.problems import note

#: How far (relative) a camera's aspect ratio may be from the frames' and still count as the
#: same shape at another size. 1% takes in sizes rounded to whole or even pixels (854x480
#: against 16:9, 0.08%; 0.6% for frames 160 px high) and a codec's padding of 1080 rows to
#: 1088 (0.74%); the nearest different shapes are at least 1.7% apart (2.35:1 against
#: 2.39:1; 16:9 against 1.85:1 is 4%, against 16:10 10%, against 4:3 25%), and so are
#: anamorphic pixels (a 720x480 picture shown at 16:9 is 19% off, 1440x1080 HDV 25%),
#: whose intrinsics must be given at the stored pixels, fx and fy apart.
ASPECT_TOLERANCE = 0.01
_TOLD: set[tuple[str, tuple[int, int], tuple[int, int]]] = set()  # rescalings said once per process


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


def camera_at_frames(camera: Camera, size: tuple[int, int], source: str) -> tuple[Camera, Provenance]:
    """``camera`` for frames of ``size`` (width, height) px: as it is at their size, else rescaled
    from a size of the same aspect ratio (within ``ASPECT_TOLERANCE``), said once on stderr.

    Args:
        source: where the camera came from (a file, "hfov 90 deg"), for the messages.

    Returns:
        The camera, and for a rescaled one ``{"camera_rescaled": "640x360 to 854x480"}`` for
        the results (empty otherwise).

    Raises:
        HmbenchError: the camera's aspect ratio is not the frames'; the message gives both sizes.
    """
    width, height = size
    have = (camera.width, camera.height)
    if have == (width, height) or width <= 0 or height <= 0:
        return camera, {}
    mismatch = (camera.width / camera.height) / (width / height) - 1.0
    if abs(mismatch) > ASPECT_TOLERANCE:
        raise HmbenchError(
            f"{source}: the camera is for {camera.width}x{camera.height} frames (aspect "
            f"{camera.width / camera.height:.3f}) but the frames are {width}x{height} ({width / height:.3f}): "
            "intrinsics of another aspect ratio do not fit them (another crop, or anamorphic pixels), and "
            "rescaling cannot make them right",
            hint=f"give intrinsics calibrated at {width}x{height}, the frames' own pixels (fx and fy apart for "
                 "non-square pixels), or the horizontal field of view instead (predict --hfov DEG, ?hfov=DEG in "
                 "the dataset argument); hmbench sync --fit-camera --write fits a camera.json once the wrong one "
                 "is moved away")
    rescaled = f"{camera.width}x{camera.height} to {width}x{height}"
    if (source, have, size) not in _TOLD:
        _TOLD.add((source, have, size))
        note(f"{source}: the camera is for {camera.width}x{camera.height} frames and these are {width}x{height} "
             f"(the same aspect ratio within {ASPECT_TOLERANCE:.0%}): its intrinsics are rescaled to them")
    return camera.scaled(width, height), {"camera_rescaled": rescaled}
