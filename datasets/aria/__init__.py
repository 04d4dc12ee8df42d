"""Project Aria VRS recordings, with MPS trajectories or the IMU's gyro as ground truth.

- ``library``: projectaria-tools, imported on first use; its console log captured.
- ``streams``: the camera and IMU streams by sensor label, their times, raw gyro samples.
- ``rectify``: the fisheye (Fisheye624) as an upright pinhole, with the library's calibration.
- ``frames``: ``AriaFrames``, one camera stream read by index, rectified.
- ``trajectory``: where an MPS trajectory sits beside a VRS file; reading it as a track.
- ``imu``: truth from the gyro, rectified, on the device clock, in the camera's axes.
- ``recording``: one VRS file as a ``recording.Recording``.
- ``dataset``: ``AriaDataset``, the ``aria`` adapter.
"""
