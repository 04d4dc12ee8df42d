"""Videos whose gyro Gyroflow's telemetry-parser reads (GoPro, Sony, Insta360, DJI, .gcsv logs, ...).

- ``library``: telemetry-parser, imported on first use; one file's reading of it (``parse``).
- ``motion``: the gyro (or the image orientation of stabilised footage) in camera axes, as a track.
- ``dataset``: ``TelemetryDataset``, the ``telemetry`` adapter, and the lens of each file.
"""
