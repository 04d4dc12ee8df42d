"""Pupil Labs Neon recordings (head-worn eye-tracking glasses), truth from their IMU's gyro.

- ``library``: pupil-labs-neon-recording, imported on first use.
- ``files``: the files of a native recording folder, by part, checked before the library reads them.
- ``recording``: one folder as ``recording.Recording``s (one per part with a scene video):
  frames undistorted with the recording's calibration, the gyro in the scene camera's axes.
- ``dataset``: ``NeonDataset``, the ``neon`` adapter.
"""
