"""The synthetic egocentric dataset: a head camera rotating in a rendered lab, with hands.

Modules, one job each:

- ``config``: presets (``lab``, ``textured``, ``blank``), the ``PRESET:key=value`` grammar, validation.
- ``motion``: the head-motion process (fixations, minimum-jerk turns, nods, tremor, sway).
- ``textures``: procedural textures (drapes, floor, ceiling, toys, the partner).
- ``scene``: the lab's planes (room, table, partner) and the partner's own motion.
- ``hands``: hand sprites and their screen-space visits.
- ``render``: rasterising textured planar layers, anti-aliased, with a label image.
- ``effects``: motion blur, auto-exposure, sensor noise, JPEG.
- ``groundtruth``: exact flow, hand mask and occlusions from labels and homographies.
- ``sequence``: one sequence's motion, hands, effects and its frame renderer.
- ``framecache``: the optional memory-mapped frame cache.
- ``dataset``: ``SyntheticDataset``, the registered ``synthetic`` dataset.
- ``export``: writing sequences in the recording format.
- ``inspect``: the montage and speed-histogram pictures.
"""
