"""``hmbench sync PATH``: estimate (and optionally write) the clock offset of recordings."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:  # imported where used, so that `hmbench --help` stays fast
    from rich.console import Console

    from hmbench_datasets.recording.camera_fit import FocalFit
    from hmbench_datasets.recording.recording import Recording
    from hmbench_datasets.recording.sync import SyncResult

VIDEO_SUFFIXES = (".mp4", ".mov", ".m4v")


@click.command("sync")
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--write", is_flag=True, help="store the estimate as time_offset_s in each recording.json")
@click.option("--force", is_flag=True, help="with --write: also write estimates whose verdict is 'unreliable'")
@click.option("--max-offset", "max_offset_s", type=click.FloatRange(min=0.01), default=1.0, show_default=True,
              help="search this many seconds either side of the current offset")
@click.option("--start", "start_s", type=float, default=0.0, show_default=True, help="use video from this time (s)")
@click.option("--duration", "duration_s", type=click.FloatRange(min=1.0), default=60.0, show_default=True,
              help="seconds of video to use (flow is computed for every frame)")
@click.option("--fit-camera", is_flag=True,
              help="also fit the focal length: the scale that maps the gyro's rotation onto the optical flow")
@click.option("--pivot", type=click.Choice(["head", "none"]), default="head", show_default=True,
              help="--fit-camera: head (the camera turns about the neck, the scene ~3 m away, as kornia-rotation "
                   "assumes) or none (a gimbal, a tripod head)")
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def sync(path: Path, write: bool, force: bool, max_offset_s: float, start_s: float, duration_s: float,
         fit_camera: bool, pivot: str, as_json: bool) -> None:
    """Estimate the video-sensor clock offset of the recording(s) at PATH, and with
    --fit-camera the camera's focal length.

    Correlates the image's rotation speed (optical flow) with the sensor's over candidate
    offsets and prints the best (time_offset_s: t_video = t_sensor - offset) with Pearson's
    r at the peak and its margin over the next peak. PATH is a recording directory, a
    directory of recordings, a GoPro MP4, another video whose gyro telemetry-parser reads, or
    a Neon recording folder. --fit-camera then finds, at that offset, the focal length (square
    pixels, at the frames' own size, shown in the table) under which the gyro's rotations best
    predict the flow, and --write stores it as camera.json (a recording) or NAME.camera.json
    beside a video file (with the lens profile its frames were undistorted with).

    \b
    Examples:
      hmbench sync recordings/walk01                    # print the offset and its verdict
      hmbench sync clip.mp4 --fit-camera --write        # a video with a gyro: offset and focal length
    """
    from rich.console import Console
    from rich.table import Table

    from hmbench_datasets.recording.manifest import update_manifest
    from hmbench_datasets.recording.sync import estimate_offset

    err = Console(stderr=True)
    recordings, is_video, kind = _open(path, write, fit_camera)
    results = []
    for rec in recordings:
        err.print(f"sync {rec.name}: optical flow over {duration_s:g} s ...", highlight=False)
        results.append(estimate_offset(rec, max_offset_s=max_offset_s, start_s=start_s, duration_s=duration_s))
    fits = [_fit_camera(rec, res, pivot, start_s, duration_s, err) for rec, res in zip(recordings, results)] \
        if fit_camera else []
    cameras_written = [_write_camera(rec, fit, path if is_video else None, err) if write else None
                       for rec, fit in zip(recordings, fits)]
    written = []
    if write and kind == "recording":
        for rec, res in zip(recordings, results):
            if res.verdict == "unreliable" and not force:
                err.print(f"[yellow]not written[/] {rec.name}: estimate unreliable (r = {res.correlation:.2f}); "
                          "use --force to write it anyway", highlight=False)
                continue
            update_manifest(rec.info["manifest"], time_offset_s=round(res.offset_s, 4))
            written.append(rec.name)
            err.print(f"wrote time_offset_s = {res.offset_s:.4f} to {rec.info['manifest']}", highlight=False)
    if as_json:
        rows = [dict(r.to_dict(), written=r.name in written) for r in results]
        for row, rec, fit, wrote in zip(rows, recordings, fits, cameras_written):
            row["camera"] = dict(fit.to_dict(), frames_px=list(rec.frames.size),  # the size fx_px is at
                                 written=None if wrote is None else str(wrote))
        click.echo(json.dumps(rows, indent=2))
        return
    table = Table(title="clock offsets (t_video = t_sensor - offset)")
    for col in ("recording", "current offset (s)", "estimated offset (s)", "r at peak", "margin", "verdict", "pairs"):
        table.add_column(col)
    for r in results:
        colour = {"good": "green", "weak": "yellow"}.get(r.verdict, "red")
        table.add_row(r.name, f"{r.current_offset_s:+.4f}", f"{r.offset_s:+.4f}", f"{r.correlation:.3f}",
                      f"{r.margin:.3f}", f"[{colour}]{r.verdict}[/]", str(r.pairs))
    Console().print(table)
    if fits:
        cams = Table(title="focal length fitted to the gyro (square pixels, at the frames' own size)")
        for col in ("recording", "frames (px)", "hfov (deg)", "fx (px)", "before: hfov (deg)", "pairs",
                    "pitch+yaw (deg)", "verdict"):
            cams.add_column(col)
        for rec, fit in zip(recordings, fits):
            before = "–" if rec.camera is None else f"{rec.camera.hfov_deg:.1f}"
            colour = {"good": "green", "weak": "yellow"}.get(fit.verdict, "red")
            cams.add_row(rec.name, f"{rec.frames.size[0]}x{rec.frames.size[1]}",
                         "–" if fit.camera is None else f"{fit.hfov_deg:.1f}",
                         "–" if fit.camera is None else f"{fit.camera.fx:.1f}", before, str(fit.pairs),
                         f"{fit.turn_deg:.0f}", f"[{colour}]{fit.verdict}[/]")
        Console().print(cams)


def _open(path: Path, write: bool, fit_camera: bool) -> tuple[list[Recording], bool, str]:
    """The recordings at ``path``, whether it is one video file, and its kind (``recording``,
    ``gopro``, ``telemetry``, ``neon``), refusing a ``--write`` with nothing to write to."""
    from hmbench.errors import HmbenchError
    from hmbench_datasets.telemetry.dataset import VIDEO_SUFFIXES as CAMERA_SUFFIXES

    if path.is_file() and path.suffix.lower() in set(VIDEO_SUFFIXES) | CAMERA_SUFFIXES:
        if write and not fit_camera:
            raise HmbenchError(f"{path}: a video file has no manifest to write a clock offset to",
                               hint="its telemetry shares the camera's clock; --write with --fit-camera writes "
                                    "its NAME.camera.json")
        from hmbench_datasets.gopro.telemetry import has_telemetry

        if has_telemetry(path):
            from hmbench_datasets.gopro.dataset import load_gopro

            return [load_gopro(path, path.stem)], True, "gopro"
        from hmbench_datasets.telemetry.dataset import load_telemetry

        return [load_telemetry(path, path.stem, {})], True, "telemetry"
    from hmbench_datasets.neon.files import is_neon_folder

    if is_neon_folder(path):
        if write:
            raise HmbenchError(f"{path}: a Neon recording keeps its clock and its calibration in its own files",
                               hint="leave out --write: the offset and the fitted camera are reported, not written")
        from hmbench_datasets.neon.dataset import NeonDataset

        return NeonDataset(str(path)).recordings, False, "neon"
    from hmbench_datasets.recording.dataset import RecordingDataset

    return RecordingDataset(str(path)).recordings, False, "recording"


def _fit_camera(rec: Recording, offset: SyncResult, pivot: str, start_s: float, duration_s: float,
                err: Console) -> FocalFit:
    """The focal length of ``rec`` at the clock offset just estimated (the current one if unreliable)."""
    from hmbench_datasets.recording.camera_fit import fit_focal_length

    shift = 0.0 if offset.verdict == "unreliable" else offset.offset_s - rec.time_offset_s
    err.print(f"fit camera {rec.name}: flow against the gyro over {duration_s:g} s ...", highlight=False)
    fit = fit_focal_length(rec, start_s=start_s, duration_s=duration_s, offset_shift_s=shift,
                           pivot_m=(0.0, 0.10, -0.09) if pivot == "head" else None)
    if fit.camera is None:
        why = {"too little motion": "it turns too little in pitch and yaw (at least 10 degrees over 8 pairs)",
               "mostly roll": "it turns almost only about the optical axis, which moves the image the same "
                              "whatever the focal length"}[fit.verdict]
        err.print(f"[yellow]no focal length[/] for {rec.name}: {why}; use a stretch with head turns "
                  "(--start, --duration)", highlight=False, soft_wrap=True)
    return fit


def _write_camera(rec: Recording, fit: FocalFit, video_file: Path | None, err: Console) -> Path | None:
    """Store a fitted camera: NAME.camera.json beside a video file, camera.json in a recording."""
    from hmbench.results import atomic_write_json
    from hmbench_datasets.recording.camera_fit import camera_json
    from hmbench_datasets.recording.manifest import update_manifest

    if fit.camera is None:
        return None
    if fit.verdict != "good":
        err.print(f"[yellow]not written[/] camera of {rec.name}: the fit is {fit.verdict}", highlight=False)
        return None
    written = camera_json(fit)
    profile = str(rec.info.get("lens_profile_source") or "")
    if profile:  # the fit is of the undistorted frames: the next read must undistort them alike
        written["lens_profile"] = profile.removeprefix("lens_profiles/").removesuffix(".json") \
            if profile.startswith("lens_profiles/") else profile
    if video_file is not None:
        target = video_file.with_suffix(".camera.json")
    else:
        manifest = Path(rec.info["manifest"])
        target = manifest.parent / "camera.json"
        update_manifest(manifest, camera="camera.json")  # the manifest's own "camera" would win otherwise
    atomic_write_json(target, written)
    err.print(f"wrote {target} (hfov {fit.hfov_deg:.1f} degrees)", highlight=False)
    return target
