"""``kornia-rotation``: the camera rotation fitted robustly to dense optical flow.

Per pair, in seven steps (option names are the keys of ``DEFAULTS``, defaults in brackets):

1. **Flow**: OpenCV DIS through ``hmbench.flow`` (``flow_method`` [dis, the medium preset]),
   sampled every ``grid_step_px`` [4] pixels (32 x 32 vectors at 128 x 128).
2. **Trust weights** in [0, 1]: ``min(1, lambda / min_texture)`` [1e-4], ``lambda`` the
   smaller eigenvalue of the first frame's 5 x 5 structure tensor (OpenCV
   ``cornerMinEigenVal`` on the uint8 frame: flat walls count little); 0 for vectors that
   leave the frame.
3. **Rotation** (torch, batched, ``hmbench_estimators.rotation_fit``), three parameters in
   step 6's motion model. RANSAC over 2-vector minimal samples (``n_hypotheses`` [64])
   scores MSAC credit, residuals truncated at ``ransac_threshold_px`` [1], summed per cell
   of a ``blocks`` x ``blocks`` [4] grid, each cell full once ``block_cap`` [0.3] of its
   vectors agree: the winner explains many parts of the image rather than one large hand.
   ``irls_iterations`` [3] Gauss-Newton steps on SO(3) with Tukey-biweight weights then
   refine it (``tukey_c_px`` [1.5]: vectors further off, such as hands, toys and people
   moving on their own, get weight 0).
4. **Large motion** (``prealign`` [true]; ``hmbench_estimators.rotation_retry``, matching in
   ``image_matching``). DIS loses motion beyond ~25 px (about 15 degrees per ``Δt`` at a 70
   degree field of view) and then often settles on a small wrong rotation. So
   ``template_grid`` ** 2 [16] template matches (normalised cross-correlation of
   ``template_patch_px`` [8] pixel patches in the frames reduced to ``template_frame_px``
   [32] pixels square; any length; a match counts above ``template_min_ncc`` [0.6]) are made
   per pair, and a pair is retried when the fit explains less than ``retry_below`` [0.6] of
   its trusted flow or, with ``check_templates`` [true], when fewer than that share of the
   matched templates agree with it within ``template_agree_px`` [8] (off: only the first
   test, and templates only for the pairs it sends back). Candidates: the global shifts of
   the two largest clusters of template displacements (within ``shift_cluster_px`` [10]
   they vote together; shifts under ``min_shift_px`` [8] are left to DIS), and the rotations
   over ``min_candidate_deg`` [2] degrees fitted to the template and to ORB matches (for
   fast roll; RANSAC threshold ``match_ransac_threshold_px`` [6], Tukey ``match_tukey_c_px``
   [8], at least ``orb_min_inliers`` [8] inliers). A candidate that moves the frame's
   corners and centre within ``same_warp_px`` [8] of where the first fit or an earlier
   candidate moves them is skipped (DIS follows such a residual by itself). Each
   pre-aligns the second frame, DIS runs again and the rotation is refitted;
   ``retry_iterations`` [0] refines every candidate that many times (RANSAC again) before
   the choice. The candidate whose rotation best aligns the frames (the
   texture-weighted share of pixels whose ``photometric_window_px`` [7] square normalised
   cross-correlation exceeds ``photometric_min_ncc`` [0.8]) wins, except that a larger
   rotation within ``prefer_motion_margin`` [0.1] of that score is preferred: a region that
   stays put while the view streams by is more likely the wearer's hand than the world. A
   winner that is not the first fit is refined ``winner_refinements`` [1] times: warp by it,
   DIS again with ``retry_flow_method`` [dis], IRLS from it.
5. **Roll refinement.** DIS's smoothness term shrinks flow gradients, so rolls come out
   short: pairs with more than ``refine_roll_deg`` [1.5] degrees of roll are fitted again
   (IRLS from the first estimate) on the flow computed after warping the second frame by
   the first estimate (``refine_flow_method`` [dis-fast]: only a small residual is left).
6. **Motion model.** A head camera turns about ``pivot_m`` [(0, 0.10, -0.09) m: 10 cm below
   and 9 cm behind it, the neck], so it also translates, by ``t = (I - R_rel^T) pivot``, and
   the scene's parallax adds to the rotation's flow. The fit assumes a fronto-parallel scene
   at ``scene_distance_m`` [3 m], so the motion is the homography ``K (R_rel^T + t e_z^T /
   d) K^-1`` (RANSAC's minimal solutions take the parallax out in two fixed-point steps).
   ``scene_distance_m=None`` (JSON ``null``) is the rotation-only model
   ``x_second ~ K R_rel^T K^-1 x_first``, exact at any angle whatever the depth: for a
   camera that turns about its own centre (a gimbal). ``max_inverse_depth_m`` [0: off] > 0
   instead gives each vector the inverse depth in ``[0, max_inverse_depth_m]`` that explains
   its parallax.
7. **Answer**: ``omega = rotvec(R_rel) / dt``, the speed its norm in deg/s. **NaN** where the
   inliers' block coverage is below ``min_support`` [0.05] (too little trustworthy flow: a
   textureless view, a hand filling the frame), and where the data cannot fix the rotation
   (fewer than 3 inliers, singular or ill-conditioned normal equations, non-finite flow;
   ``RotationFit.determined``). No input makes the estimator raise: degenerate pairs get NaN.

A pair without intrinsics is an error unless ``assume_hfov_deg`` [None] gives the
horizontal field of view (degrees) of a centred camera with square pixels to assume.
``seed`` [0] seeds RANSAC's samples, the same for every pair, so a pair's answer does not
depend on its batch.

Convention: ``omega`` is in rad/s in the first camera's frame, x right, y down, z forward,
with ``R_rel = R_first^T R_second`` (as ``Pair.angular_velocity``).

The solver (steps 3 and 6, ``angular_velocity_from_flow``) runs on ``self.device``
("cpu" or "cuda", one code path) and is differentiable with respect to the flow. On the
CPU each flow thread fits its own share of the batch, with one torch thread each.

Fails when the view is textureless (NaN, or the few textured things decide); when a hand or
another object moving on its own covers as much of the view as the static background (it
may be followed instead); when the camera translates more than a turn about the neck
explains, or the scene is much nearer than ``scene_distance_m``; and when very fast turns
leave too little overlap between the frames. Measured results, why each default is what it
is, and the alternatives tried and left out: docs/estimators/kornia-rotation.md.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from hmbench import flow as hflow
from hmbench import geometry, threads
from hmbench.errors import HmbenchError
from hmbench.estimator import Estimator
from hmbench.pair import Camera, Pair
from hmbench_estimators import rotation_retry
from hmbench_estimators.image_matching import prealigned_flow, texture_weight
from hmbench_estimators.kornia_options import DEFAULTS as PAIR_DEFAULTS
from hmbench_estimators.kornia_options import PAIR_OPTIONS
from hmbench_estimators.reference_rates import ReferenceRates
from hmbench_estimators.rotation_fit import fit_rotation

_CAMERA_HINT = (
    "put a camera.json (width, height, fx, fy, cx, cy in pixels) next to the recording, "
    "or assume a horizontal field of view with --option kornia-rotation.assume_hfov_deg=70 "
    "(degrees; the camera is then taken as centred with square pixels)"
)

#: Every option (``kornia_options.PAIR_OPTIONS``) by name, with its default.
DEFAULTS: dict[str, Any] = PAIR_DEFAULTS

#: A pair's two (H, W) uint8 grey frames.
Greys = tuple[np.ndarray, np.ndarray]
#: ``KorniaRotationEstimator._prepare`` of a pair: its grey frames, their (H, W, 2) flow
#: without pre-alignment and the first frame's (H, W) texture weights.
Prepared = tuple[Greys, np.ndarray, np.ndarray]


class KorniaRotationEstimator(ReferenceRates, Estimator):
    """Angular velocity from the camera rotation fitted robustly to dense flow.

    Config (keyword arguments, all optional, defaults in ``DEFAULTS``; see the module
    docstring): ``flow_method``, ``grid_step_px``, ``min_texture``, ``n_hypotheses``,
    ``ransac_threshold_px``, ``irls_iterations``, ``tukey_c_px``, ``blocks``,
    ``block_cap``, ``prealign`` (False: no large-motion retry), ``retry_below``,
    ``check_templates``, ``retry_iterations``, ``winner_refinements``, ``retry_flow_method``,
    ``prefer_motion_margin``, the retry's thresholds (``template_grid``,
    ``template_frame_px``, ``template_patch_px``, ``template_min_ncc``,
    ``template_agree_px``, ``shift_cluster_px``, ``min_shift_px``,
    ``match_ransac_threshold_px``, ``match_tukey_c_px``, ``orb_min_inliers``,
    ``min_candidate_deg``, ``same_warp_px``, ``photometric_window_px``,
    ``photometric_min_ncc``: step 4), ``pivot_m``, ``scene_distance_m`` (metres, or None for the
    rotation-only model) and ``max_inverse_depth_m``, ``refine_roll_deg``,
    ``refine_flow_method``, ``min_support``, ``assume_hfov_deg`` (horizontal field of
    view, degrees, of the centred camera assumed for pairs without intrinsics) and
    ``seed`` (RANSAC samples; the same for every pair, so a pair's answer does not depend
    on its batch).

    Convention: ``estimate_angular_velocity_batch`` returns ``rotvec(R_rel) / dt`` in the
    first camera's frame, x right, y down, z forward (``hmbench.pair.Pair``).
    """

    name = "kornia-rotation"
    version = "5"
    needs = frozenset({"camera"})

    options = PAIR_OPTIONS

    def __init__(self, **config: Any) -> None:
        opts = self.resolve_options(config)  # unknown names and values out of range raise here
        super().__init__(**{key: opts[key] for key in config})  # describe(): the given options only
        self.opts = opts

    def resolved_config(self) -> dict[str, Any]:
        """Every option, ``DEFAULTS`` applied."""
        return dict(self.opts)

    def estimate(self, pair: Pair) -> float:
        """Angular speed in deg/s for one pair; NaN if too little trustworthy flow."""
        return float(self.estimate_batch([pair])[0])

    def estimate_batch(self, pairs: Sequence[Pair]) -> np.ndarray:
        """(B,) float64 deg/s: the norm of ``estimate_angular_velocity_batch``."""
        return np.degrees(np.linalg.norm(self.estimate_angular_velocity_batch(pairs), axis=1))

    def estimate_angular_velocity_batch(self, pairs: Sequence[Pair]) -> np.ndarray:
        """(B, 3) float64 rad/s in the first camera's frame; NaN rows where unknown.

        Convention: camera axes x right, y down, z forward; ``omega = rotvec(R_rel) / dt``
        with ``R_rel = R_first^T R_second`` (see ``hmbench.pair.Pair``).

        Raises:
            HmbenchError: a pair has no camera and ``assume_hfov_deg`` is not set.
        """
        out = np.full((len(pairs), 3), np.nan)
        by_shape: dict[tuple[int, int], list[int]] = {}
        for i, p in enumerate(pairs):
            by_shape.setdefault(tuple(p.first.shape[:2]), []).append(i)
        dev = torch.device(self.device)
        with torch_threads(dev):
            for idx in by_shape.values():
                # One share of the pairs per flow thread, each estimated on its own (flow and
                # solver), so that the solver too runs on both cores. Shares interleave
                # (every n-th pair): fast head turns, which take extra flows, come in runs of
                # consecutive pairs, and contiguous halves would leave one thread idle.
                n = 1 if dev.type != "cpu" else min(len(idx), threads.pool_threads())
                shares = [idx[k::n] for k in range(n)]
                results = threads.thread_map(lambda share: self._estimate_group([pairs[i] for i in share]),
                                           shares, workers=n)
                for share, omega in zip(shares, results):
                    out[share] = omega
        return out

    def angular_velocity_from_flow(
        self, flow: torch.Tensor, K: torch.Tensor, dt_s: torch.Tensor, weight: torch.Tensor | None = None,
        init_omega: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The robust rotation fit on dense flow: torch, batched, differentiable in ``flow``.

        Args:
            flow: (B, H, W, 2) float pixels, first -> second (``hmbench.flow`` layout).
            K: (B, 3, 3) float intrinsics at this resolution.
            dt_s: (B,) float seconds between the frames.
            weight: (B, H, W) float trust in [0, 1] (``texture_weight``); None trusts all.
            init_omega: (B, 3) rad/s, an estimate to refine instead of running RANSAC.

        Returns:
            omega: (B, 3) rad/s, first camera frame (NaN rows where support is too low);
            coverage: (B,) in [0, 1], how much of the image the weighted inliers cover;
            explained: (B,) in [0, 1], coverage over the coverage of all weighted vectors
            (the share of the trustworthy flow that the rotation explains).
        """
        o = self.opts
        step = int(o["grid_step_px"])
        B, H, W, _ = flow.shape
        dtype = flow.dtype if flow.dtype in (torch.float32, torch.float64) else torch.float32
        dev = flow.device
        off = step // 2
        vec = flow[:, off::step, off::step].to(dtype)  # (B, h, w, 2)
        h, w = vec.shape[1:3]
        vs = torch.arange(off, H, step, dtype=dtype, device=dev)
        us = torch.arange(off, W, step, dtype=dtype, device=dev)
        vv, uu = torch.meshgrid(vs, us, indexing="ij")
        pts = torch.stack([uu, vv], dim=-1).reshape(1, h * w, 2).expand(B, -1, -1)
        vec = vec.reshape(B, h * w, 2)
        wt = torch.ones(B, h * w, dtype=dtype, device=dev) if weight is None else \
            weight[:, off::step, off::step].reshape(B, h * w).to(dtype)
        tgt = pts + vec
        in_frame = (tgt[..., 0] >= 0) & (tgt[..., 0] <= W - 1) & (tgt[..., 1] >= 0) & (tgt[..., 1] <= H - 1)
        wt = wt * in_frame

        nb = int(o["blocks"])
        by = (torch.arange(h, device=dev) * nb) // h
        bx = (torch.arange(w, device=dev) * nb) // w
        blocks = (by.view(-1, 1) * nb + bx.view(1, -1)).reshape(-1)
        fit = fit_rotation(
            pts, vec, wt, K.to(dev, dtype),
            n_hypotheses=int(o["n_hypotheses"]),
            ransac_threshold_px=float(o["ransac_threshold_px"]),
            irls_iterations=int(o["irls_iterations"]),
            tukey_c_px=float(o["tukey_c_px"]),
            uniforms=self._uniforms(int(o["n_hypotheses"]), dev, dtype),
            blocks=blocks,
            block_cap=float(o["block_cap"]),
            score_points=(torch.arange(0, h, 2, device=dev).view(-1, 1) * w
                          + torch.arange(0, w, 2, device=dev).view(1, -1)).reshape(-1),
            init_rotvec=None if init_omega is None else init_omega.to(dev, dtype) * dt_s.to(dev, dtype).unsqueeze(1),
            pivot_m=None if o["pivot_m"] is None else torch.tensor(o["pivot_m"], dtype=dtype, device=dev),
            max_inverse_depth_m=float(o["max_inverse_depth_m"]),
            scene_inverse_depth_m=self._scene_inverse_depth_m,
        )
        omega = fit.rotvec / dt_s.to(dev, dtype).unsqueeze(1)
        ok = ((fit.coverage >= float(o["min_support"])) & fit.determined).unsqueeze(1)
        explained = fit.coverage / fit.evidence.clamp_min(1e-6)
        return torch.where(ok, omega, torch.full_like(omega, float("nan"))), fit.coverage, explained

    # ----------------------------------------------------------------- internals

    def _estimate_group(self, group: list[Pair]) -> np.ndarray:
        """(B, 3) rad/s for pairs of one frame size."""
        o = self.opts
        K = np.stack([self._camera(p).K for p in group])
        dt = np.array([p.dt for p in group])
        prep = threads.thread_map(lambda p: self._prepare(p.first, p.second), group)
        tex = [t for _, _, t in prep]
        omega, _, explained = self._fit(np.stack([f for _, f, _ in prep]), np.stack(tex), K, dt)
        if o["prealign"]:
            rotation_retry.retry_doubtful_pairs(self, omega, explained, prep, K, dt)
        # DIS's smoothness term shrinks flow gradients: a roll of 4 degrees per pair comes
        # out ~3 % short. Pairs with more roll than ``refine_roll_deg`` are fitted again on
        # the residual flow after warping the second frame by the first estimate.
        roll_deg = np.degrees(np.abs(omega[:, 2] * dt))
        refine = [j for j in range(len(group)) if roll_deg[j] > float(o["refine_roll_deg"])]
        if refine:
            self._refine(refine, omega, [g for g, _, _ in prep], tex, K, dt, o["refine_flow_method"])
        return omega

    def _refine(self, idx: list[int], omega: np.ndarray, greys: Sequence[Greys] | Mapping[int, Greys],
                tex: Sequence[np.ndarray] | Mapping[int, np.ndarray], K: np.ndarray, dt: np.ndarray,
                flow_method: str) -> None:
        """Fit the pairs ``idx`` again on the flow left after warping each second frame by its
        current estimate (``flow_method``; IRLS from that estimate), in place in ``omega``
        ((B, 3) rad/s); a refit without an answer keeps the estimate.

        ``greys[j]``: pair j's (H, W) uint8 grey frames; ``tex[j]``: its (H, W) texture weights;
        ``omega[j]`` finite for each j in ``idx``.
        """
        flows = threads.thread_map(lambda j: prealigned_flow(
            *greys[j], self._known_homography(K[j], omega[j] * dt[j]), flow_method), idx)
        refit, _, _ = self._fit(np.stack(flows), np.stack([tex[j] for j in idx]), K[idx], dt[idx], init=omega[idx])
        for r, j in enumerate(idx):
            if np.all(np.isfinite(refit[r])):
                omega[j] = refit[r]

    def _fit(self, flows: np.ndarray, tex: np.ndarray, K: np.ndarray, dt: np.ndarray,
             init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``angular_velocity_from_flow`` on numpy arrays: (omega, coverage, explained) as numpy."""
        dev = torch.device(self.device)
        with torch.no_grad():
            out = self.angular_velocity_from_flow(
                torch.from_numpy(flows).to(dev),
                torch.from_numpy(K).to(dev, torch.float32),
                torch.from_numpy(dt).to(dev, torch.float32),
                weight=torch.from_numpy(tex).to(dev),
                init_omega=None if init is None else torch.from_numpy(init).to(dev, torch.float32),
            )
        omega, coverage, explained = (t.double().cpu().numpy() for t in out)
        return omega, coverage, explained

    def _prepare(self, first: np.ndarray, second: np.ndarray) -> Prepared:
        """Grey frames, flow without pre-alignment and texture weights of one pair."""
        a, b = hflow.grey(first), hflow.grey(second)
        flow = hflow.pair_flow(a, b, self.opts["flow_method"])  # the pair's own frames: shared within a run
        return (a, b), flow, texture_weight(a, self.opts["min_texture"])

    @property
    def _scene_inverse_depth_m(self) -> float:
        dist = self.opts["scene_distance_m"]
        if dist is None or self.opts["pivot_m"] is None or float(self.opts["max_inverse_depth_m"]) > 0:
            return 0.0  # no pivot, or a depth per vector instead
        return 1.0 / float(dist)

    def _homography(self, K: np.ndarray, rotvec: np.ndarray) -> np.ndarray | None:
        """(3, 3) first-frame pixels -> second-frame pixels for the rotation ``rotvec`` (3,) rad
        under the fit's model (``hmbench.geometry.pivot_plane_homography``): ``K R_rel^T K^-1``
        for a pure rotation, and with ``scene_distance_m`` the plane at that distance seen
        from a camera turning about ``pivot_m``; None for a NaN rotation."""
        if not np.all(np.isfinite(rotvec)):
            return None
        return geometry.pivot_plane_homography(K, geometry.rotvec_to_matrix(rotvec), self.opts["pivot_m"],
                                               self._scene_inverse_depth_m)

    def _known_homography(self, K: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
        """``_homography`` of a rotation that the caller has checked is finite."""
        H = self._homography(K, rotvec)
        assert H is not None  # only a NaN rotation has none
        return H

    def _uniforms(self, n_hypotheses: int, dev: torch.device, dtype: torch.dtype) -> torch.Tensor:
        """(2 * n_hypotheses,) seeded numbers that pick RANSAC samples: the same for every pair."""
        gen = torch.Generator(device=dev).manual_seed(int(self.opts["seed"]))
        return torch.rand(2 * n_hypotheses, generator=gen, device=dev, dtype=dtype)

    def _camera(self, pair: Pair) -> Camera:
        if pair.camera is not None:
            return pair.camera
        dist = self.opts["scene_distance_m"]
        if dist is not None and not (isinstance(dist, (int, float)) and not isinstance(dist, bool) and dist > 0):
            raise HmbenchError(f"scene_distance_m must be a positive distance in metres, got {dist}",
                               hint="e.g. 3 for a room; leave it unset for a pure rotation")
        hfov = self.opts["assume_hfov_deg"]
        if hfov is None:
            where = pair.pair_id or pair.meta.get("sequence") or "a pair"
            raise HmbenchError(f"{self.name} needs camera intrinsics, but {where} has none", hint=_CAMERA_HINT)
        height, width = pair.first.shape[:2]
        return Camera.from_fov(width, height, float(hfov))


@contextlib.contextmanager
def torch_threads(device: torch.device) -> Iterator[None]:
    """One torch thread per caller for the (small) CPU solves: OpenMP workers competing
    with the flow threads cost ~10x the CPU time of a single thread. CUDA is left alone."""
    if device.type != "cpu":
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
