"""``kornia-rotation``: the camera rotation fitted robustly to dense optical flow.

Per pair (thresholds are the ``DEFAULTS``, all options of the estimator):

1. **Flow** (CPU): OpenCV DIS through ``hmbench.flow`` (``flow_method``, the medium
   preset), sampled every ``grid_step_px`` = 4 pixels (32 x 32 vectors at 128 x 128).
2. **Trust weights** in [0, 1]: ``min(1, lambda / min_texture)``, ``lambda`` the smaller
   eigenvalue of the first frame's 5 x 5 structure tensor (OpenCV ``cornerMinEigenVal``
   on the uint8 frame, ``min_texture`` = 1e-4; flat walls count little), and 0 for
   vectors that leave the frame.
   A forward-backward check was tried and left out: it doubles the flow cost and did not
   help on the test scenes.
3. **Rotation** (torch, batched, ``hmbench_estimators.rotation_fit``): 3 parameters, the
   rotation of a head camera turning about the neck (step 6; with ``scene_distance_m``
   unset, the rotation-only model ``x_second ~ K R_rel^T K^-1 x_first``, exact at any
   angle and linear in ``omega`` for small rotations). RANSAC over 2-vector minimal samples (64
   hypotheses) scores MSAC credit, residuals truncated at ``ransac_threshold_px`` = 1 px,
   summed per image block (4 x 4 blocks, each full once ``block_cap`` = 30 % of its
   vectors agree), so the winner explains many parts of the image rather than one large
   hand. Gauss-Newton on SO(3) with Tukey-biweight IRLS then refines it (3 steps,
   ``tukey_c_px`` = 1.5 px: vectors further from the model, such as hands, toys and people
   moving on their own, get weight 0).
4. **Large motion.** DIS loses motion beyond ~25 px (about 15 degrees per ``Δt`` at a 70
   degree field of view) and then often settles on a small wrong rotation. So 16 coarse
   template matches (normalised cross-correlation at 32 x 32, any length) are made for
   every pair, and a pair is tried again when the fit explains less than ``retry_below`` =
   60 % of its trusted flow or fewer than 60 % of the matched templates agree with it
   within 8 px (``check_templates``; off, only the first test is made, and templates only
   for the pairs it sends back: ~1.4x the pairs per second, but a pair whose flow DIS lost
   with a wrong rotation that explains it well is no longer caught; 1 of 380 textured
   dev pairs). The retry computes DIS again after pre-aligning the second frame by each
   candidate: the global shifts of the two largest clusters of template displacements, and
   the rotations fitted to the template and to ORB matches (rotation invariant, for fast
   roll). Each candidate is then refined ``retry_iterations`` = 2 times (warp by it,
   DIS again with ``retry_flow_method``, refit): DIS recovers only part of a residual
   over ~10 px, and the lab's periodic drapes hold it ~25 % short. The candidate whose rotation best aligns the
   frames (texture-weighted share of pixels whose 7 x 7 normalised cross-correlation
   exceeds 0.8) wins, except that a larger rotation within ``prefer_motion_margin`` = 0.1
   of that score is preferred: a region that stays put while the view streams by is more
   likely the wearer's hand than the world.
5. **Roll refinement.** DIS's smoothness term shrinks flow gradients, so a roll of 4
   degrees per pair comes out ~3 % short. Pairs with more than ``refine_roll_deg`` = 1.5
   degrees of roll are fitted again (IRLS from the first estimate) on the flow computed
   after warping the second frame by the first estimate, where only a small residual is
   left for DIS (``refine_flow_method``, the fast preset, suffices).
6. **Pivot model.** A head camera turns about ``pivot_m`` (default 10 cm below and 9 cm
   behind it, the neck), so it also translates, by ``t = (I - R_rel^T) pivot``, and the
   scene's parallax adds to the rotation's flow: read as rotation, it makes speeds ~2-3 %
   too high in a room. The fit therefore assumes the scene at ``scene_distance_m`` = 3 m
   (a fronto-parallel plane, so the motion is the homography ``K (R_rel^T + t e_z^T / d)
   K^-1``; RANSAC's minimal solutions take the parallax out in two fixed-point steps).
   The distance cannot be read from the flow itself: fitted as a fourth parameter, even
   on exact flow of the textured synthetic room it removed only half of the bias. On the
   synthetic textured room (hands and effects off) WME fell from 0.57 to 0.13 degrees per
   ``Δt`` on the test split (0.49 to 0.13 on a dev seed, 0.13-0.30 there for an assumed
   2-4 m); a camera that turns about its own centre (a gimbal) should set
   ``scene_distance_m`` to None (JSON ``null``): with 3 m its speeds come out ~2 % low.
   Opt-in instead,
   ``max_inverse_depth_m`` > 0 gives each vector the inverse depth in
   ``[0, max_inverse_depth_m]`` that explains its parallax, but a yaw about a pivot
   behind the camera is nearly a sideways translation, so on pure rotation it takes ~10 %
   of the yaw as parallax.
7. ``omega = rotvec(R_rel) / dt`` (rad/s, first camera frame, as ``Pair.angular_velocity``);
   the speed is its norm in deg/s. **NaN** where the inliers' block coverage is below
   ``min_support`` = 5 %: too little trustworthy flow (a textureless view, a hand
   filling the frame), and where the data cannot fix the rotation (fewer than 3 inliers,
   singular or ill-conditioned normal equations, non-finite flow; ``RotationFit.determined``).
   No input makes the estimator raise: degenerate pairs get NaN.

The solver (steps 3 and 6, ``angular_velocity_from_flow``) runs on ``self.device``
("cpu" or "cuda", one code path) and is differentiable with respect to the flow. On the
CPU each flow thread fits its own share of the batch, with one torch thread each.

Fails when: the view is textureless (white walls: NaN, or the few textured things decide);
a hand or another object moving on its own covers as much of the view as the static
background does (it may be followed instead); the camera translates more than a turn
about the neck explains, or the scene is much nearer than ``scene_distance_m`` (a toy
held 40 cm away moves more than the model expects); and very fast rotations leave too
little overlap between the frames.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
import torch

from hmbench import flow as hflow
from hmbench import geometry, threads
from hmbench.errors import HmbenchError
from hmbench.estimator import Estimator
from hmbench.pair import Camera, Pair
from hmbench_estimators.rotation_fit import fit_rotation

_CAMERA_HINT = (
    "put a camera.json (width, height, fx, fy, cx, cy in pixels) next to the recording, "
    "or assume a horizontal field of view with --option kornia-rotation.assume_hfov_deg=70 "
    "(degrees; the camera is then taken as centred with square pixels)"
)

DEFAULTS: dict[str, Any] = {
    "flow_method": "dis",
    "grid_step_px": 4,
    "min_texture": 1e-4,
    "n_hypotheses": 64,
    "ransac_threshold_px": 1.0,
    "irls_iterations": 3,
    "tukey_c_px": 1.5,
    "blocks": 4,
    "block_cap": 0.3,
    "prealign": True,
    "retry_below": 0.6,
    "check_templates": True,
    "retry_iterations": 2,
    "prefer_motion_margin": 0.1,
    "refine_roll_deg": 1.5,
    "refine_flow_method": "dis-fast",
    "retry_flow_method": "dis",
    "min_support": 0.05,
    "pivot_m": (0.0, 0.10, -0.09),
    "max_inverse_depth_m": 0.0,
    "scene_distance_m": 3.0,
    "assume_hfov_deg": None,
    "seed": 0,
}


class KorniaRotationEstimator(Estimator):
    """Angular velocity from the camera rotation fitted robustly to dense flow.

    Config (keyword arguments, all optional, defaults in ``DEFAULTS``; see the module
    docstring): ``flow_method``, ``grid_step_px``, ``min_texture``, ``n_hypotheses``,
    ``ransac_threshold_px``, ``irls_iterations``, ``tukey_c_px``, ``blocks``,
    ``block_cap``, ``prealign`` (False: no large-motion retry), ``retry_below``,
    ``check_templates``, ``retry_iterations``, ``retry_flow_method``,
    ``prefer_motion_margin``, ``pivot_m``, ``scene_distance_m`` (metres, or None for the
    rotation-only model) and ``max_inverse_depth_m``, ``refine_roll_deg``,
    ``refine_flow_method``, ``min_support``, ``assume_hfov_deg`` (horizontal field of
    view, degrees, of the centred camera assumed for pairs without intrinsics) and
    ``seed`` (RANSAC samples; the same for every pair, so a pair's answer does not depend
    on its batch).

    Convention: ``estimate_angular_velocity_batch`` returns ``rotvec(R_rel) / dt`` in the
    first camera's frame, x right, y down, z forward (``hmbench.pair.Pair``).
    """

    name = "kornia-rotation"
    version = "2"
    needs = frozenset({"camera"})

    def __init__(self, **config: Any) -> None:
        unknown = sorted(set(config) - set(DEFAULTS))
        if unknown:
            raise HmbenchError(
                f"unknown option(s) for {self.name}: {', '.join(unknown)}",
                hint=f"valid options: {', '.join(DEFAULTS)}",
            )
        super().__init__(**config)
        self.opts = {**DEFAULTS, **config}
        for key in ("flow_method", "refine_flow_method", "retry_flow_method"):
            if self.opts[key] not in hflow.METHODS:
                raise HmbenchError(
                    f"unknown {key} {self.opts[key]!r} for {self.name}",
                    hint=f"choose one of {', '.join(hflow.METHODS)}",
                )
        for key in ("prealign", "check_templates"):
            if not isinstance(self.opts[key], bool):
                raise HmbenchError(f"{key} must be true or false for {self.name}, got {self.opts[key]!r}",
                                   hint=f"e.g. --option {self.name}.{key}=false")
        dist = self.opts["scene_distance_m"]
        if dist is not None and not (isinstance(dist, (int, float)) and not isinstance(dist, bool) and dist > 0):
            raise HmbenchError(f"scene_distance_m must be a positive distance in metres, got {dist}",
                               hint="e.g. 3 for a room; leave it unset for a pure rotation")
        hfov = self.opts["assume_hfov_deg"]
        if hfov is not None and not 0.0 < float(hfov) < 180.0:
            raise HmbenchError(
                f"assume_hfov_deg must be in (0, 180) degrees, got {hfov}",
                hint="a typical head-mounted camera has a horizontal field of view of 60-120 degrees",
            )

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
        with _torch_threads(dev):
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
            low = [not explained[j] >= float(o["retry_below"]) for j in range(len(group))]
            need = [j for j in range(len(group)) if o["check_templates"] or low[j]]
            tmpl = dict(zip(need, threads.thread_map(lambda j: template_matches(*prep[j][0]), need)))
            retry = [j for j in need if low[j] or not templates_agree(
                tmpl[j], self._homography(K[j], omega[j] * dt[j]), float(o["retry_below"]))]
            if retry:
                self._retry(retry, omega, prep, K, dt, tmpl)
        # DIS's smoothness term shrinks flow gradients: a roll of 4 degrees per pair comes
        # out ~3 % short. Pairs with more roll than ``refine_roll_deg`` are fitted again on
        # the residual flow after warping the second frame by the first estimate.
        roll_deg = np.degrees(np.abs(omega[:, 2] * dt))
        refine = [j for j in range(len(group)) if roll_deg[j] > float(o["refine_roll_deg"])]
        if refine:
            flows = threads.thread_map(lambda j: prealigned_flow(
                *prep[j][0], self._homography(K[j], omega[j] * dt[j]), o["refine_flow_method"]), refine)
            om2, _, _ = self._fit(np.stack(flows), np.stack([tex[j] for j in refine]), K[refine], dt[refine],
                                  init=omega[refine])
            for r, j in enumerate(refine):
                if np.all(np.isfinite(om2[r])):
                    omega[j] = om2[r]
        return omega

    def _retry(self, retry: list[int], omega: np.ndarray, prep: list, K: np.ndarray, dt: np.ndarray,
               templates: dict[int, tuple]) -> None:
        """Try pre-aligned flows for the pairs ``retry``; update ``omega`` (B, 3) in place.

        ``templates``: each retried pair's ``template_matches``, by its index.

        Candidates: global shifts of template-match clusters, and the rotations fitted to
        the template and the ORB matches. The first fit and each candidate's are compared
        by ``photometric_agreement``: coverage would favour the pre-alignment itself
        (where DIS finds no residual, the flow is the pre-alignment's).
        """
        greys = {j: prep[j][0] for j in retry}
        tex = {j: prep[j][2] for j in retry}
        tmpl = [templates[j] for j in retry]
        orbs = threads.thread_map(lambda j: orb_matches(*greys[j]), retry)
        rot_t = self._fit_matches(tmpl, K[retry])
        rot_o = self._fit_matches(orbs, K[retry], min_inliers=8)
        extra = threads.thread_map(
            lambda r: self._prealigned_flows(*greys[retry[r]], K[retry[r]], tmpl[r][1][tmpl[r][2]],
                                             [rot_t[r], rot_o[r]], omega[retry[r]] * dt[retry[r]]),
            list(range(len(retry))))
        owner = [j for j, flows in zip(retry, extra) for _ in flows]
        if not owner:
            return
        om2, _, _ = self._fit(np.stack([f for flows in extra for f in flows]), np.stack([tex[j] for j in owner]),
                              K[owner], dt[owner])
        for _ in range(int(self.opts["retry_iterations"])):
            # DIS recovers only part of a residual motion of ~10 px or more (and periodic
            # texture such as drapes holds it there): warp by each candidate, compute the
            # flow again and refit, so that candidates converge before they are compared.
            live = [r for r in range(len(owner)) if np.all(np.isfinite(om2[r]))]
            if not live:
                break
            flows = threads.thread_map(lambda r: prealigned_flow(
                *greys[owner[r]], self._homography(K[owner[r]], om2[r] * dt[owner[r]]),
                self.opts["retry_flow_method"]), live)
            js = [owner[r] for r in live]
            om3, _, _ = self._fit(np.stack(flows), np.stack([tex[j] for j in js]), K[js], dt[js])
            for q, r in enumerate(live):
                if np.all(np.isfinite(om3[q])):
                    om2[r] = om3[q]
        cands: dict[int, list[np.ndarray]] = {j: [omega[j].copy()] for j in retry}
        for r, j in enumerate(owner):
            cands[j].append(om2[r])
        scores = threads.thread_map(
            lambda j: [photometric_agreement(*greys[j], tex[j], self._homography(K[j], w * dt[j])) for w in cands[j]],
            retry)
        margin = float(self.opts["prefer_motion_margin"])
        for j, sc in zip(retry, scores):
            size = [np.linalg.norm(c) if np.all(np.isfinite(c)) else -1.0 for c in cands[j]]
            omega[j] = cands[j][preferred_candidate(sc, size, margin)]

    def _fit(self, flows: np.ndarray, tex: np.ndarray, K: np.ndarray, dt: np.ndarray, init: np.ndarray | None = None):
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
        return tuple(t.double().cpu().numpy() for t in out)

    def _prepare(self, first: np.ndarray, second: np.ndarray):
        """Grey frames, flow without pre-alignment and texture weights of one pair."""
        a, b = hflow.grey(first), hflow.grey(second)
        flow = hflow.dense_flow(a, b, self.opts["flow_method"])
        return (a, b), flow, texture_weight(a, self.opts["min_texture"])

    def _prealigned_flows(self, a: np.ndarray, b: np.ndarray, K: np.ndarray, disp: np.ndarray,
                          rotvecs: list[np.ndarray], first: np.ndarray) -> list[np.ndarray]:
        """(H, W, 2) float32 flows a -> b, each computed after pre-aligning ``b``.

        Pre-alignments: the global shifts of the largest clusters of the coarse
        displacements ``disp`` (T, 2), and each rotation in ``rotvecs`` ((3,) rad) that is
        finite and over 2 degrees, as its homography; those that move the frame within
        4 px of the first fit ``first`` (3,) rad, or of an earlier candidate, are skipped.
        """
        warps = [np.array([[1.0, 0.0, sx], [0.0, 1.0, sy], [0.0, 0.0, 1.0]]) for sx, sy in shift_clusters_px(disp)]
        for r in rotvecs:
            if np.all(np.isfinite(r)) and np.linalg.norm(r) > np.radians(2.0):
                warps.append(self._homography(K, r))
        height, width = a.shape
        probe_x = np.array([0.0, width - 1, 0.0, width - 1, (width - 1) / 2])
        probe_y = np.array([0.0, 0.0, height - 1, height - 1, (height - 1) / 2])

        def where(Hm):  # (5, 2) where Hm takes the corners and the centre; NaN (never "seen") behind the camera
            return np.stack(warp_points_px(Hm, probe_x, probe_y), axis=1)

        seen = []
        if np.all(np.isfinite(first)):
            seen.append(where(self._homography(K, first)))
        out = []
        for Hm in warps:
            w = where(Hm)
            if any(np.abs(w - s).max() < 4.0 for s in seen):
                continue
            seen.append(w)
            out.append(prealigned_flow(a, b, Hm, self.opts["flow_method"]))
        return out

    def _fit_matches(self, matches: list, K: np.ndarray, min_inliers: int = 3) -> np.ndarray:
        """(R, 3) rad: rotation fitted to each pair's sparse matches; NaN where too few agree.

        Args:
            matches: R tuples ``(points (T, 2), displacements (T, 2), ok (T,))``, one T.
            K: (R, 3, 3) intrinsics.
        """
        dev = torch.device(self.device)
        pts = torch.from_numpy(np.stack([m[0] for m in matches])).to(dev, torch.float32)
        disp = torch.from_numpy(np.stack([m[1] for m in matches])).to(dev, torch.float32)
        ok = torch.from_numpy(np.stack([m[2] for m in matches])).to(dev, torch.float32)
        with torch.no_grad():
            fit = fit_rotation(pts, disp, ok, torch.from_numpy(K).to(dev, torch.float32), n_hypotheses=64,
                               ransac_threshold_px=6.0, irls_iterations=3, tukey_c_px=8.0,
                               uniforms=self._uniforms(64, dev, torch.float32), min_inliers=min_inliers)
        rotvec = fit.rotvec.double().cpu().numpy()
        rotvec[~fit.determined.cpu().numpy()] = np.nan
        return rotvec

    @property
    def _scene_inverse_depth_m(self) -> float:
        dist = self.opts["scene_distance_m"]
        if dist is None or self.opts["pivot_m"] is None or float(self.opts["max_inverse_depth_m"]) > 0:
            return 0.0  # no pivot, or a depth per vector instead
        return 1.0 / float(dist)

    def _homography(self, K: np.ndarray, rotvec: np.ndarray) -> np.ndarray | None:
        """(3, 3) first-frame pixels -> second-frame pixels for the rotation ``rotvec`` (3,) rad
        under the fit's model: ``K R_rel^T K^-1`` for a pure rotation, and with
        ``scene_distance_m`` the plane at that distance seen from a camera turning about
        ``pivot_m``, ``K (M + rho t e_z^T) K^-1``; None for a NaN rotation."""
        if not np.all(np.isfinite(rotvec)):
            return None
        M = geometry.rotvec_to_matrix(rotvec).T
        rho = self._scene_inverse_depth_m
        if rho > 0:
            pivot = np.asarray(self.opts["pivot_m"], dtype=float)
            M = M + rho * np.outer(pivot - M @ pivot, [0.0, 0.0, 1.0])
        return K @ M @ np.linalg.inv(K)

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


def preferred_candidate(scores: Sequence[float], sizes: Sequence[float], margin: float) -> int:
    """Index of the pre-alignment candidate a retry keeps.

    The best ``photometric_agreement`` wins, except that a larger rotation scoring within
    ``margin`` of it is preferred (the best-scoring such one; ties: the first): a region
    that stays put while the rest of the view streams by is more likely the wearer's hand
    than the world.

    Args:
        scores: (C,) each candidate's photometric agreement.
        sizes: (C,) each candidate's rotation size (any measure that grows with the angle),
            -1 where the rotation is unknown.
    """
    best = int(np.argmax(scores))
    close = [k for k in range(len(scores)) if scores[k] >= scores[best] - margin and sizes[k] > sizes[best]]
    if close:
        best = max(close, key=lambda k: scores[k])
    return best


def templates_agree(matches, H: np.ndarray | None, share: float, radius_px: float = 8.0) -> bool:
    """True unless the template matches contradict the motion ``H`` (3, 3), a homography.

    Contradict: at least 3 templates matched, and fewer than ``share`` of them lie within
    ``radius_px`` of where ``H`` takes them (None, an unknown motion, always contradicts).
    DIS loses motion beyond ~25 px and then often settles on a small wrong rotation that
    explains its flow well; the templates see the large motion.
    """
    pts, disp, ok = matches
    if H is None:
        return False
    if ok.sum() < 3:
        return True
    p = pts[ok].astype(np.float64)
    predicted = np.stack(warp_points_px(H, p[:, 0], p[:, 1]), axis=1) - p
    # A template the motion takes behind the camera (NaN) does not agree with it.
    return bool(np.mean(np.linalg.norm(predicted - disp[ok], axis=1) < radius_px) >= share)


def texture_weight(grey: np.ndarray, min_texture: float = 1e-4) -> np.ndarray:
    """(H, W) float32 in [0, 1]: ``min(1, lambda / min_texture)`` of (H, W) uint8 grey.

    ``lambda`` is the smaller eigenvalue of the 5 x 5 structure tensor (OpenCV's
    ``cornerMinEigenVal``, aperture 3): large at corners and texture, near 0 on flat
    regions and along straight edges (where flow is ambiguous).
    """
    lam = cv2.cornerMinEigenVal(grey, 5, 3)
    return np.clip(lam / min_texture, 0.0, 1.0).astype(np.float32)


def prealigned_flow(a: np.ndarray, b: np.ndarray, H: np.ndarray, method: str) -> np.ndarray:
    """(H, W, 2) float32 flow a -> b, computed as DIS flow from ``a`` to ``b`` warped by ``H``.

    Args:
        a, b: (H, W) uint8 grey frames.
        H: (3, 3) homography mapping ``a``'s pixels near where they appear in ``b``.
        method: ``hmbench.flow`` method.

    Returns:
        ``H(p + residual(p)) - p``: the residual flow to the warped frame carried back to
        ``b``'s pixels.
    """
    height, width = a.shape
    shift = np.allclose(H[2], [0.0, 0.0, 1.0]) and np.allclose(H[:2, :2], np.eye(2))
    if shift and np.allclose(H[:2, 2], np.round(H[:2, 2])):
        flags = cv2.INTER_NEAREST  # a whole-pixel shift: no resampling blur
    else:
        flags = cv2.INTER_LINEAR
    warped = cv2.warpPerspective(b, H, (width, height), flags=flags | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REPLICATE)
    res = hflow.dense_flow(a, warped, method)
    u, v = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    x, y = warp_points_px(H.astype(np.float32), u + res[..., 0], v + res[..., 1])
    out = np.empty_like(res)
    out[..., 0] = x - u
    out[..., 1] = y - v
    return out


def warp_points_px(H: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the homography ``H`` (3, 3) takes the pixels ``(x, y)`` (arrays of one shape).

    NaN where ``H`` takes a pixel to infinity or behind the camera (homogeneous ``z <= 0``;
    a rotation's homography ``K M K^-1`` keeps ``z > 0`` in view): a warp that divides by
    zero gives no position, which the fit then ignores (it drops non-finite vectors). A
    non-finite pixel has no position either.
    """
    finite = np.isfinite(x) & np.isfinite(y)
    x, y = np.where(finite, x, 0).astype(x.dtype, copy=False), np.where(finite, y, 0).astype(y.dtype, copy=False)
    z = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    ahead = finite & (z > 1e-6)
    zs = np.where(ahead, z, 1.0).astype(z.dtype)
    nan = np.array(np.nan, dtype=z.dtype)
    return (np.where(ahead, (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / zs, nan),
            np.where(ahead, (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / zs, nan))


def photometric_agreement(a: np.ndarray, b: np.ndarray, tex: np.ndarray, H: np.ndarray | None,
                          window: int = 7, min_ncc: float = 0.8) -> float:
    """How well a motion aligns the frames: the texture-weighted share of matching pixels.

    ``b`` is warped onto ``a`` by the motion's homography ``H``; a pixel matches when the
    normalised cross-correlation of its ``window`` x ``window`` neighbourhoods exceeds
    ``min_ncc`` (insensitive to exposure changes, and smooth regions that a misalignment
    leaves similar do not pass for aligned).

    Args:
        a, b: (H, W) uint8 grey frames.
        tex: (H, W) float32 texture weights of ``a`` (``texture_weight``).
        H: (3, 3) first-frame pixels -> second-frame pixels (``_homography``); None (an
            unknown motion) scores -1.

    Returns:
        The weighted share of ``a``'s pixels inside the warped ``b`` that match; 0 when
        less than a tenth of ``a``'s texture stays in view.
    """
    if H is None:
        return -1.0
    height, width = a.shape
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    warped = cv2.warpPerspective(b.astype(np.float32), H, (width, height), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    inside = cv2.warpPerspective(np.ones_like(b, np.float32), H, (width, height), flags=flags,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0.999
    x = a.astype(np.float32)
    box = lambda img: cv2.boxFilter(img, -1, (window, window), borderType=cv2.BORDER_REFLECT)
    mx, my = box(x), box(warped)
    cov = box(x * warped) - mx * my
    var = (box(x * x) - mx * mx) * (box(warped * warped) - my * my)
    ncc = cov / np.sqrt(np.maximum(var, 1e-6))
    overlap = float((tex * inside).sum())
    if overlap <= 0 or overlap < 0.1 * float(tex.sum()):
        return 0.0
    return float((tex * (inside & (ncc > min_ncc))).sum()) / overlap


def template_matches(a: np.ndarray, b: np.ndarray, *, size: int = 32, template: int = 8, grid: int = 4,
                     min_ncc: float = 0.6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coarse correspondences with no limit on their length, for pre-alignment.

    Both frames are reduced to ``size`` x ``size``, and a ``grid`` x ``grid`` lattice of
    ``template``-pixel patches of ``a`` is matched over all of ``b`` (normalised
    cross-correlation); a match counts when textured and above ``min_ncc``.

    Args:
        a, b: (H, W) uint8 grey frames.

    Returns:
        points: (T, 2) float32 patch centres in ``a``, pixels; displacements: (T, 2)
        float32, pixels, to the match in ``b``; ok: (T,) bool. ``T = grid ** 2``.
    """
    height, width = a.shape
    kx, ky = width / size, height / size
    a2 = cv2.resize(a, (size, size), interpolation=cv2.INTER_AREA)
    b2 = cv2.resize(b, (size, size), interpolation=cv2.INTER_AREA)
    starts = np.linspace(0, size - template, grid).round().astype(int)
    ys, xs = np.meshgrid(starts, starts, indexing="ij")
    ys, xs = ys.ravel(), xs.ravel()
    offs = np.arange(template)
    patches = a2[(ys[:, None] + offs)[:, :, None], (xs[:, None] + offs)[:, None, :]]  # (T, t, t)
    textured = patches.reshape(len(ys), -1).std(axis=1) >= 2.0  # a flat patch would match anywhere
    pts = np.stack([(xs + template / 2) * kx - 0.5, (ys + template / 2) * ky - 0.5], axis=1).astype(np.float32)
    disp = np.zeros((len(ys), 2), np.float32)
    ok = np.zeros(len(ys), bool)
    for i in np.flatnonzero(textured):
        scores = cv2.matchTemplate(b2, np.ascontiguousarray(patches[i]), cv2.TM_CCOEFF_NORMED)
        _, ncc, _, (x1, y1) = cv2.minMaxLoc(scores)
        disp[i] = ((x1 - xs[i]) * kx, (y1 - ys[i]) * ky)
        ok[i] = ncc >= min_ncc
    return pts, disp, ok


_orb = threading.local()
ORB_PARAMS = {"nfeatures": 300, "scaleFactor": 1.2, "nlevels": 3, "edgeThreshold": 8, "patchSize": 15,
              "fastThreshold": 10}


def orb_matches(a: np.ndarray, b: np.ndarray, max_matches: int = 128) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ORB keypoint matches (cross-checked): rotation-invariant coarse correspondences.

    Args:
        a, b: (H, W) uint8 grey frames.

    Returns:
        points: (M, 2) float32 in ``a``; displacements: (M, 2) float32 to ``b``; ok: (M,)
        bool. ``M = max_matches``; rows past the matches found are padding (ok False).
    """
    tools = getattr(_orb, "tools", None)
    if tools is None:
        tools = _orb.tools = (cv2.ORB_create(**ORB_PARAMS), cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True))
    orb, matcher = tools
    pts = np.zeros((max_matches, 2), np.float32)
    disp = np.zeros((max_matches, 2), np.float32)
    ok = np.zeros(max_matches, bool)
    k1, d1 = orb.detectAndCompute(a, None)
    k2, d2 = orb.detectAndCompute(b, None)
    if d1 is None or d2 is None:
        return pts, disp, ok
    found = sorted(matcher.match(d1, d2), key=lambda m: m.distance)[:max_matches]
    for i, m in enumerate(found):
        pts[i] = k1[m.queryIdx].pt
        disp[i] = np.subtract(k2[m.trainIdx].pt, k1[m.queryIdx].pt)
        ok[i] = True
    return pts, disp, ok


def shift_clusters_px(disp: np.ndarray, radius_px: float = 10.0, min_shift_px: float = 8.0,
                      max_candidates: int = 2) -> list[tuple[int, int]]:
    """Whole-pixel global shifts (dx, dy): the means of the largest clusters of ``disp``.

    Args:
        disp: (T, 2) displacements, pixels (``template_matches``).
        radius_px: displacements closer than this vote together.
        min_shift_px: shorter shifts are left out (DIS finds them by itself).
        max_candidates: clusters to return, largest first.

    A hand or toy moving on its own forms its own cluster, so the caller tries each.
    """
    out: list[tuple[int, int]] = []
    v = np.asarray(disp, dtype=np.float64).reshape(-1, 2)
    while len(v) and len(out) < max_candidates:
        near = np.linalg.norm(v[:, None] - v[None], axis=-1) < radius_px
        i = int(near.sum(axis=1).argmax())
        dx, dy = v[near[i]].mean(axis=0)
        if np.hypot(dx, dy) >= min_shift_px:
            out.append((int(round(dx)), int(round(dy))))
        v = v[~near[i]]
    return out


@contextlib.contextmanager
def _torch_threads(device: torch.device):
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
