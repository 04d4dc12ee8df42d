"""Registers hmbench's built-in dataset adapters through the public ``hmbench`` entry-point group.

``hmbench predict`` asks each registered dataset whether it ``opens`` a path, so the order
here does not decide which one reads a file: ``gopro`` and ``recording`` recognise their
sources (answer 2), ``neon`` a Neon folder (2), ``telemetry`` any other video whose gyro
telemetry-parser reads (1.5: below ``gopro``, above ``video``), ``video`` reads any other
footage (answers 1).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import hmbench

if TYPE_CHECKING:
    import click

    from hmbench.hookspecs import Register


@hmbench.hookimpl
def register_datasets(register: Register) -> None:
    register("hmbench_datasets.synthetic.dataset:SyntheticDataset", name="synthetic",
             summary="Rendered head camera rotating in a lab with moving hands; exact truth and flow (default)")
    register("hmbench_datasets.recording.dataset:RecordingDataset", name="recording",
             summary="Your recordings: video or frames with gyro or orientation (recording:DIR, see README)")
    register("hmbench_datasets.gopro.dataset:GoProDataset", name="gopro",
             summary="GoPro MP4 files, truth from their embedded GPMF gyro (gopro:FILE_OR_DIR)")
    register("hmbench_datasets.aria.dataset:AriaDataset", name="aria",
             summary="Project Aria VRS files (AEA, ADT, Ego-Exo4D, HOT3D, Nymeria); "
                     "truth from MPS or the gyro (aria:FILE_OR_DIR)")
    register("hmbench_datasets.neon.dataset:NeonDataset", name="neon",
             summary="Pupil Labs Neon eye-tracker recordings; truth from their IMU's gyro (neon:FOLDER)")
    register("hmbench_datasets.telemetry.dataset:TelemetryDataset", name="telemetry",
             summary="Any video whose gyro Gyroflow's telemetry-parser reads: GoPro, Sony, Insta360, DJI, .gcsv "
                     "(telemetry:FILE_OR_DIR)")
    register("hmbench_datasets.video.dataset:VideoDataset", name="video",
             summary="Footage without a sensor, for hmbench predict: a video file or a folder of frames (video:PATH)")


@hmbench.hookimpl
def register_commands(cli: click.Group) -> None:
    from hmbench_datasets.recording.cli import sync
    from hmbench_datasets.synthetic.cli import export, inspect

    for command in (sync, export, inspect):
        cli.add_command(command)
