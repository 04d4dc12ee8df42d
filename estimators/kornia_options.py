"""The options of ``kornia-rotation`` and ``kornia-rotation-clip``, declared (``hmbench.EstimatorOption``).

Each option's default, type, allowed values and one line of meaning; the module docstring
of ``kornia_rotation`` says how each step uses them and why the defaults are what they are.
``DEFAULTS`` are the defaults by name.
"""

from __future__ import annotations

from typing import Any

from hmbench import flow as hflow
from hmbench.option_schema import EstimatorOption


def _number(name: str, default: float | None, help: str, low: float | None = 0.0, high: float | None = None, *,
            low_open: bool = False, high_open: bool = False, nullable: bool = False) -> EstimatorOption:
    return EstimatorOption(name, default, help, type="float", low=low, high=high, low_open=low_open,
                           high_open=high_open, nullable=nullable)


def _count(name: str, default: int, help: str, low: int = 1) -> EstimatorOption:
    return EstimatorOption(name, default, help, type="int", low=low)


def _switch(name: str, default: bool, help: str) -> EstimatorOption:
    return EstimatorOption(name, default, help, type="bool")


def _flow(name: str, default: str, help: str) -> EstimatorOption:
    return EstimatorOption(name, default, help, type="str", choices=hflow.METHODS)


#: ``kornia-rotation``'s options, in the order of its steps.
PAIR_OPTIONS: tuple[EstimatorOption, ...] = (
    _flow("flow_method", "dis", "dense optical flow the rotation is fitted to"),
    _count("grid_step_px", 4, "flow vectors sampled every this many pixels"),
    _number("min_texture", 1e-4, "structure-tensor eigenvalue at which a vector is fully trusted", low_open=True),
    _count("n_hypotheses", 64, "RANSAC hypotheses per pair (0: none, the linear start)", low=0),
    _number("ransac_threshold_px", 1.0, "RANSAC residual truncation, pixels", low_open=True),
    _count("irls_iterations", 3, "Gauss-Newton / Tukey IRLS refinement steps", low=0),
    _number("tukey_c_px", 1.5, "Tukey biweight width, pixels: vectors further off get weight 0", low_open=True),
    _count("blocks", 4, "image blocks per side that RANSAC credit is summed over"),
    _number("block_cap", 0.3, "share of a block's vectors that makes it full", high=1.0, low_open=True),
    _switch("prealign", True, "the large-motion retry (false: none)"),
    _number("retry_below", 0.6, "retry a pair whose fit explains less than this share of its trusted flow",
            high=1.0),
    _switch("check_templates", True, "also retry when the matched templates disagree with the fit"),
    _count("retry_iterations", 0, "refinements of every retry candidate before the choice", low=0),
    _count("winner_refinements", 1, "refinements of the retry's chosen candidate", low=0),
    _number("prefer_motion_margin", 0.1, "photometric score margin within which the larger rotation wins"),
    _count("template_grid", 4, "coarse templates per side (template_grid ** 2 in all)"),
    _count("template_frame_px", 32, "side of the reduced frames the templates are matched in, pixels"),
    _count("template_patch_px", 8, "template patch side, pixels"),
    _number("template_min_ncc", 0.6, "normalised cross-correlation a template match needs", low=-1.0, high=1.0),
    _number("template_agree_px", 8.0, "a template agrees with a fit within this many pixels", low_open=True),
    _number("shift_cluster_px", 10.0, "template displacements this close vote together, pixels", low_open=True),
    _number("min_shift_px", 8.0, "global shifts below this are left to DIS, pixels"),
    _number("match_ransac_threshold_px", 6.0, "RANSAC threshold of the template and ORB rotation fits, pixels",
            low_open=True),
    _number("match_tukey_c_px", 8.0, "Tukey width of the template and ORB rotation fits, pixels", low_open=True),
    _count("orb_min_inliers", 8, "ORB inliers a candidate rotation needs", low=0),
    _number("min_candidate_deg", 2.0, "fitted rotations under this are no candidate, degrees"),
    _number("same_warp_px", 8.0, "a candidate that moves the frame within this of an earlier one is skipped, "
            "pixels"),
    _count("photometric_window_px", 7, "window of the photometric agreement, pixels"),
    _number("photometric_min_ncc", 0.8, "normalised cross-correlation a pixel needs to agree", low=-1.0, high=1.0),
    _number("refine_roll_deg", 1.5, "pairs rolling more than this are fitted again after a warp, degrees"),
    _flow("refine_flow_method", "dis-fast", "flow of the roll refinement"),
    _flow("retry_flow_method", "dis", "flow of the retry's refinement"),
    _number("min_support", 0.05, "NaN below this block coverage of the inliers", high=1.0),
    EstimatorOption("pivot_m", (0.0, 0.10, -0.09), "point the head turns about, metres in the camera frame "
                    "(x right, y down, z forward)", type="floats", length=3, nullable=True),
    _number("max_inverse_depth_m", 0.0, "per-vector inverse depth up to this (0: the plane at "
            "scene_distance_m), 1/metres"),
    _number("scene_distance_m", 3.0, "distance of the scene plane, metres (null: rotation only)", low_open=True,
            nullable=True),
    _number("assume_hfov_deg", None, "horizontal field of view of the centred camera assumed for pairs "
            "without intrinsics, degrees", low_open=True, high=180.0, high_open=True, nullable=True),
    EstimatorOption("seed", 0, "seed of the RANSAC samples (the same for every pair)", type="int"),
)

#: What ``kornia-rotation-clip`` adds (step 2 of its module docstring).
CLIP_OPTIONS: tuple[EstimatorOption, ...] = (
    _switch("neighbour_retry", False, "refit a step much smaller than a neighbouring step from the neighbours'"),
    _number("neighbour_ratio", 0.5, "a step below this share of a neighbouring step is refitted", high=1.0,
            low_open=True),
    _number("neighbour_min_deg", 1.0, "the neighbouring step must turn more than this, degrees per frame"),
    _switch("second_motion", True, "fit a second rotation to the flow the first leaves unexplained"),
    _number("second_min_coverage", 0.1, "block coverage of the second rotation's inliers it needs", high=1.0),
    _number("second_min_gain_deg", 1.0, "the second rotation replaces the first when it turns this much more, "
            "degrees per frame"),
    _number("second_outlier_px", 3.0, "vectors this far from the first rotation feed the second, pixels",
            low_open=True),
    _number("border_share", 0.4, "the first rotation owns the view's border when it explains this share of the "
            "border ring's vectors (above 1: never, the check off)"),
    _number("border_margin", 0.2, "... and the second explains this share less: the first is then kept", high=1.0),
    _switch("pair_fit", True, "use the pair's own two-frame fit where it agrees with the composed rotation, both "
            "are slow, or it owns the view's border"),
    _number("pair_below_deg", 20.0, "the two-frame fit is consulted below this speed, degrees per Δt"),
    _number("pair_agree_deg", 2.0, "the two fits agree within this many degrees per Δt ..."),
    _number("pair_agree_ratio", 0.2, "... or within this share of the composed rotation", high=1.0),
    _number("pair_slow_deg", 5.0, "both fits below this many degrees per Δt count as slow"),
    _switch("track_world", True, "carry the world's motion to neighbouring steps that disagree with it"),
    _number("track_min_deg", 2.0, "a neighbour's world motion is carried when it turns at least this, degrees per "
            "frame"),
    _number("track_agree_ratio", 0.3, "a step that differs from the neighbour's by more than this share is "
            "refitted after pre-aligning by it", high=1.0),
)

DEFAULTS: dict[str, Any] = {option.name: option.default for option in PAIR_OPTIONS}
CLIP_DEFAULTS: dict[str, Any] = {**DEFAULTS, **{option.name: option.default for option in CLIP_OPTIONS}}
