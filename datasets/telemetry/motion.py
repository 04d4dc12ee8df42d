"""The truth of a telemetry-parser reading: its gyro (or image orientation) in camera axes.

Axes. When the parser knows a camera's IMU orientation it applies it (its ``Gyroscope`` group
then carries an ``Orientation`` tag) and the gyro is in Gyroflow's frame: x right, y up,
z backward, the OpenGL convention (Gyroflow's ``frame_transform.rs`` turns its rotations into
OpenCV's x right, y down, z forward by negating y and z; ``GYROFLOW_TO_CAMERA``). When it does
not (a HERO5, whose GPMF has no ``ORIN``), the samples are the IMU's channels as stored: for a
GoPro the ``gopro`` adapter's documented channel order and IMU axes map them; for another
brand the frame is assumed to be Gyroflow's and the results say so (``axes_from``). The
``axes=`` option overrides all of this (``recording``'s syntax: the camera axis of each
normalised channel, e.g. ``axes=x,-y,-z``).

Stabilisation. Electronically stabilised footage (GoPro HyperSmooth or EIS, Insta360
FlowState) moves the picture less than the body: its truth must come from the image's own
orientation. The parser gives one for GoPro files that carry CORI and IORI (its
``Quaternion`` group: CORI x IORI per frame); without it such footage is refused.

Times. The parser's gyro times start at 0 on its first sample; for the files it reads they
are on the video's clock (a GoPro's first telemetry payload starts with the first frame).
``hmbench sync`` checks the offset and ``time_offset_s=`` moves it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hmbench_datasets.gopro.telemetry import IMU_TO_CAMERA, axis_order, channels_to_imu
from hmbench_datasets.recording.problems import fail
from hmbench_datasets.recording.rotations import OrientationTrack, parse_axes, track_from_gyro, track_from_quaternions
from hmbench_datasets.telemetry.library import Parsed

#: ``v_camera = GYROFLOW_TO_CAMERA @ v_gyroflow`` (x right, y up, z back -> x right, y down, z forward).
GYROFLOW_TO_CAMERA = np.diag([1.0, -1.0, -1.0])
#: GoPro's settings tags in the parser's ``Default`` group, by their hex keys.
GOPRO_TAGS = {"VFOV": "0x56464f56", "EISA": "0x45495341", "EISE": "0x45495345", "ZFOV": "0x5a464f56",
              "PRJT": "0x50524a54"}


def gopro_settings(parsed: Parsed) -> dict[str, Any]:
    """GoPro's lens and stabilisation tags as ``gopro.settings.read_settings`` names them."""
    out = {name: parsed.tag("Default", key) for name, key in GOPRO_TAGS.items()}
    return {k: v for k, v in out.items() if v not in (None, "")}


def stabilised(parsed: Parsed) -> str | None:
    """Why the footage is electronically stabilised (a sentence), or None when it is not (or does not say)."""
    if parsed.brand == "GoPro":
        settings = gopro_settings(parsed)
        for key in ("EISA", "EISE"):
            value = str(settings.get(key, "")).strip()
            if value and value.upper() not in ("N", "N/A", "NO", "OFF"):
                return f"its GoPro {key} tag is {value!r} (HyperSmooth/EIS on)"
    for group in parsed.groups("Default"):
        meta = group.get("Metadata")
        if isinstance(meta, dict) and meta.get("is_flowstate_online") is True:
            return "its Insta360 metadata has FlowState on (is_flowstate_online)"
    return None


def camera_axes(parsed: Parsed, spec: str | None) -> tuple[np.ndarray, str]:
    """(3, 3) ``v_camera = M @ v_parser`` and where it came from (see the module docstring)."""
    if spec is not None:
        return parse_axes(spec, f"telemetry: axes={spec}"), f"axes={spec}"
    oriented = parsed.tag("Gyroscope", "Orientation")
    if oriented:
        return GYROFLOW_TO_CAMERA, f"Gyroflow's frame (the parser applied orientation {oriented!r})"
    if parsed.brand == "GoPro":
        name = str(parsed.tag("Gyroscope", "Name") or "")
        order, order_from = axis_order(parsed.model, name, None)
        return IMU_TO_CAMERA @ channels_to_imu(order), f"GoPro channels {order} ({order_from})"
    return GYROFLOW_TO_CAMERA, "assumed Gyroflow's frame (the parser names no orientation; check with hmbench run)"


def image_quaternions(parsed: Parsed) -> tuple[np.ndarray, np.ndarray] | None:
    """(N,) s times and (N, 4) ``(w, x, y, z)`` image orientations of the parser's ``Quaternion`` group, or None."""
    t, q = [], []
    for group in parsed.groups("Quaternion"):
        for item in group.get("Data") or []:
            try:
                v = item["v"]
                t.append(float(item["t"]) * 1e-3)
                q.append([float(v["w"]), float(v["x"]), float(v["y"]), float(v["z"])])
            except (KeyError, TypeError, ValueError):
                continue
    if len(t) < 2:
        return None
    t_s, quats = np.asarray(t), np.asarray(q)
    order = np.argsort(t_s, kind="stable")
    keep = np.concatenate([[True], np.diff(t_s[order]) > 0])
    return t_s[order][keep], quats[order][keep]


def truth_track(parsed: Parsed, axes: np.ndarray, offset_s: float,
                use_gyro: bool) -> tuple[OrientationTrack, dict[str, Any]]:
    """The orientation track on the video clock (``t_video = t_parser - offset_s``) and its description.

    Raises:
        HmbenchError: the footage is stabilised and has no image orientation (unless
            ``use_gyro``: the user asked for the body's gyro), or the gyro times do not increase.
    """
    why = stabilised(parsed)
    if why is not None and not use_gyro:
        image = image_quaternions(parsed)
        if image is None:
            raise fail(parsed.path, f"the footage is electronically stabilised ({why}) and telemetry-parser gives no "
                                    "image-orientation stream for it, so the gyro would overstate how the picture "
                                    "turns", "record with stabilisation off, or add ?truth=gyro to score against the "
                                         "body's motion anyway")
        t, q = image
        return (track_from_quaternions(t - offset_s, q, axes=axes, source="telemetry-image-orientation"),
                {"stabilised": why, "truth": "image orientation (parser's Quaternion group)"})
    t, w = parsed.t_s, np.radians(parsed.gyro_deg_s)
    if np.any(np.diff(t) <= 0):
        order = np.argsort(t, kind="stable")
        t, w = t[order], w[order]
        keep = np.concatenate([[True], np.diff(t) > 0])
        t, w = t[keep], w[keep]
    if t.size < 2:
        raise fail(parsed.path, "its gyro times do not increase", "the telemetry is damaged; re-copy the file")
    info = {"truth": "gyro"} if why is None else {"stabilised": why, "truth": "gyro (truth=gyro)"}
    return track_from_gyro(t - offset_s, w, axes=axes, source="telemetry-gyro"), info
