"""Gyroflow lens profiles: reading them, hmbench's copy of the database, undistorting frames.

- ``profile``: one Gyroflow lens-profile JSON (OpenCV fisheye or standard model), scaled to the footage.
- ``database``: hmbench's copy of github:gyroflow/lens_profiles (``profiles.json.gz``, CC0) and
  the profile that fits a camera's metadata.
- ``build_index``: refreshes that copy from a checkout of the database.
- ``undistort``: frames remapped onto the pinhole camera of a lens (profile or calibration).
- ``choice``: which lens a video gets (``--lens-profile``, ``camera.json``, the database, or none).
"""
