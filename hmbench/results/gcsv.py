"""Gyroflow's IMU log (``.gcsv``) from ``hmbench predict``'s rows: a video's motion without a gyro.

Gyroflow stabilises footage from a gyro log; ``hmbench predict VIDEO -e ESTIMATOR --format
gcsv`` writes one from the estimator's angular velocity instead, so footage that has no gyro
can be stabilised with a motion source whose error hmbench measures.

The file (Gyroflow's gcsv format 1.3, read by telemetry-parser's ``gyroflow/gcsv.rs``)::

    GYROFLOW IMU LOG
    version,1.3
    id,hmbench_kornia-rotation
    orientation,Xyz
    ...
    tscale,0.000001
    gscale,0.000001
    t,gx,gy,gz
    0,1523,-88011,2044
    16683,1523,-88011,2044
    ...

One row per frame interval (frame step 1, stride 1: pair ``i, i + 1``) at the interval's
mid-time on the video's clock, with the estimator's mean angular velocity over it
(``wx_rad_s, wy_rad_s, wz_rad_s``). telemetry-parser measures a gcsv's times from its first
row, so the log opens with a row at the first frame's time holding the first interval's
rate: the rows keep their place on the video's clock. Times are integers of ``tscale`` s
(microseconds), rates integers of ``gscale`` rad/s.

Convention: the columns are hmbench's camera axes (x right, y down, z forward); the
``orientation`` string ``Xyz`` maps them to Gyroflow's frame (x right, y up, z backward:
Gyroflow's ``frame_transform.rs`` negates y and z to reach OpenCV's), so telemetry-parser's
normalised reading is ``(wx, -wy, -wz)``.

A pair the estimator could not answer (NaN) is left out: Gyroflow interpolates its gyro
between the rows around the gap. How many were left out is returned and printed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hmbench.errors import HmbenchError

ORIENTATION = "Xyz"
TSCALE_S = 1e-6
GSCALE_RAD_S = 1e-6
DIRECTION = ("wx_rad_s", "wy_rad_s", "wz_rad_s")


@dataclass
class GyroLog:
    """One recording's log: its text, and how many rows were written and left out (NaN)."""

    recording: str
    text: str
    rows: int
    left_out: int


def check_columns(columns: Sequence[str], estimator: str) -> None:
    """Raise unless predict's ``columns`` carry a direction (a gcsv needs the angular velocity vector).

    Raises:
        HmbenchError: the estimator gives speed only.
    """
    if not all(c in columns for c in DIRECTION):
        raise HmbenchError(f"--format gcsv needs the angular velocity's direction, and {estimator} gives speed only",
                           hint="choose an estimator that gives direction (kornia-rotation, kornia-rotation-clip, "
                                "homography); nothing was written")


def check_protocol(frame_step: int, stride: int) -> None:
    """Raise unless pairs are consecutive frames, one per frame (what a gyro log holds).

    Raises:
        HmbenchError: another frame step or stride.
    """
    if frame_step != 1 or stride != 1:
        raise HmbenchError(f"--format gcsv writes one row per frame interval, not --frame-step {frame_step} "
                           f"--stride {stride}", hint="leave out --frame-step and --stride (gcsv uses 1 and 1)")


def recording_of(pair_id: str) -> str:
    """The recording a pair id names (``NAME:FFFFFF-FFFFFF`` -> ``NAME``)."""
    return pair_id.rsplit(":", 1)[0]


def logs(frame: pd.DataFrame, estimator: str, videos: dict[str, str] | None = None,
         lens_profiles: dict[str, str] | None = None) -> list[GyroLog]:
    """One log per recording in predict's rows (``frame``: ``pair_id, t0_s, t1_s`` and ``DIRECTION``).

    Args:
        videos: recording -> its video's file name (the log's ``videofilename``).
        lens_profiles: recording -> the Gyroflow lens profile its frames were undistorted with.

    Raises:
        HmbenchError: a recording none of whose pairs has an answer.
    """
    out = []
    for name, rows in frame.groupby(frame["pair_id"].map(recording_of), sort=False):
        t_mid = 0.5 * (rows["t0_s"].to_numpy(float) + rows["t1_s"].to_numpy(float))
        omega = rows[list(DIRECTION)].to_numpy(float)
        ok = np.all(np.isfinite(omega), axis=1) & np.isfinite(t_mid)
        if not ok.any():
            raise HmbenchError(f"{estimator} answered none of the {len(rows)} frame intervals of {name}",
                               hint="nothing was written; check the footage (hmbench predict without --format gcsv "
                                    "shows which pairs are NaN)")
        t_us = np.round(t_mid[ok] / TSCALE_S).astype(np.int64)
        g = np.round(omega[ok] / GSCALE_RAD_S).astype(np.int64)
        first_us = int(np.round(float(rows["t0_s"].min()) / TSCALE_S))
        if first_us < t_us[0]:  # the parser counts time from the first row: anchor it at the first frame
            t_us, g = np.concatenate([[first_us], t_us]), np.concatenate([g[:1], g])
        header = _header(estimator, (videos or {}).get(name), (lens_profiles or {}).get(name))
        body = "\n".join(f"{t},{x},{y},{z}" for t, (x, y, z) in zip(t_us, g))
        out.append(GyroLog(name, header + body + "\n", int(ok.sum()), int((~ok).sum())))
    return out


def _header(estimator: str, video: str | None, lens_profile: str | None) -> str:
    # Values may hold no comma: the parser splits every line as CSV.
    def clean(value: object) -> str:
        return str(value).replace(",", " ").replace("\n", " ")

    lines = ["GYROFLOW IMU LOG", "version,1.3", f"id,hmbench_{clean(estimator)}", f"orientation,{ORIENTATION}",
             f"note,angular velocity estimated from the video by hmbench {clean(estimator)} (no gyro)",
             "vendor,hmbench"]
    if video:
        lines.append(f"videofilename,{clean(video)}")
    if lens_profile:
        lines.append(f"lensprofile,{clean(lens_profile)}")
    lines += [f"tscale,{TSCALE_S:.6f}", f"gscale,{GSCALE_RAD_S:.6f}", "t,gx,gy,gz"]
    return "\n".join(lines) + "\n"


def targets(found: list[GyroLog], out: Path | None) -> list[Path | None]:
    """Where each log goes: ``out`` itself for one log (None: stdout), ``out/NAME.gcsv`` for several.

    Raises:
        HmbenchError: several logs and no folder to put them in.
    """
    if len(found) == 1:
        return [out]
    if out is None or out.suffix.lower() == ".gcsv":
        raise HmbenchError(f"--format gcsv makes {len(found)} logs here (one per video: "
                           f"{', '.join(g.recording for g in found[:4])}{' ...' if len(found) > 4 else ''})",
                           hint="give --out FOLDER: each log is written there as NAME.gcsv")
    return [out / f"{g.recording.replace('/', '_')}.gcsv" for g in found]


def write_logs(frame: pd.DataFrame, estimator: str, sources: Sequence[Any], out: Path | None) -> list[str]:
    """Write the logs of predict's rows, atomically (stdout for one log without ``out``); where they went.

    ``sources`` are ``prediction.Source``s: their datasets' recordings give each log's video
    name and the lens profile its frames were undistorted with.
    """
    import click

    from hmbench.results import atomic_write_text

    videos: dict[str, str] = {}
    profiles: dict[str, str] = {}
    for source in sources:
        for rec in getattr(source.dataset, "recordings", []):
            path = getattr(rec.frames, "path", None)
            if path is not None:
                videos[rec.name] = Path(path).name
            profile = str(rec.info.get("lens_profile_source") or "")
            if profile.startswith("lens_profiles/"):  # one of the database's: Gyroflow knows it by this name
                profiles[rec.name] = profile.removeprefix("lens_profiles/").removesuffix(".json")
    found = logs(frame, estimator, videos, profiles)
    places = targets(found, out)
    written = []
    for log, place in zip(found, places):
        if place is None:
            click.echo(log.text, nl=False)
            written.append("stdout")
        else:
            place.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(place, log.text)
            written.append(str(place))
        if log.left_out:
            click.echo(f"gcsv {log.recording}: {log.left_out} frame interval(s) without an answer left out "
                       f"({log.rows} written)", err=True)
    return written
