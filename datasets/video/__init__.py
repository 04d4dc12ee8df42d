"""Footage without a sensor: any video file OpenCV decodes, or a folder of frames.

- ``dataset``: ``VideoDataset``, the ``video`` adapter that ``hmbench predict`` opens a
  plain video or frames folder with (no truth, no benchmark splits).
"""
