"""Batched robust fitting of a pure camera rotation to flow vectors (torch).

Model: a pure rotation maps first-frame pixels to second-frame pixels by the homography
``x_second ~ K R_rel^T K^-1 x_first`` (``hmbench.geometry.rotation_homography``): three
parameters, exact at any angle, whatever the depth. For small rotations the flow it
predicts is linear in the rotation vector (the classical instantaneous rotational flow
field); the fit below uses the exact model throughout. With ``pivot_m`` the camera turns
about a point off its centre (a head camera about the neck) and so also translates; the
scene's parallax is then modelled too (``_project``), still with three parameters.

Robust estimation, for B pairs at once:

1. **RANSAC** over minimal samples: ``n_hypotheses`` pairs of flow vectors, drawn with
   probability proportional to their trust weight, each giving a rotation in closed form
   (TRIAD on the two viewing rays and their matches). Each hypothesis earns MSAC credit
   ``w * (1 - min(e^2, t^2) / t^2)`` per vector (``e`` the residual in pixels,
   ``t = ransac_threshold_px``; ``e`` from the ray angle times the focal length), summed
   per image block and capped at ``block_cap`` of the block's vectors, then averaged over
   blocks (``coverage``). The cap makes a hypothesis win by explaining many parts of the
   image rather than one large compact region (a hand close to the camera). Under the
   pivot model with one scene depth (``scene_inverse_depth_m``), each TRIAD solution first
   has the parallax taken out of its matches and residuals include it
   (``_hypotheses_with_parallax``).
2. **IRLS + Gauss-Newton on SO(3)** from the best hypothesis: ``irls_iterations`` steps
   minimising the reprojection error in pixels with weights ``w * tukey(e)``, the Tukey
   biweight ``(1 - (e / c)^2)^2`` for ``e < c = tukey_c_px`` and 0 beyond, so vectors of
   independently moving regions (hands, toys, people) get no weight at all rather than
   being averaged in. Without RANSAC (``n_hypotheses=0``) the first step from the
   identity is the linear (instantaneous) least-squares solution.

Batched over pairs (B) and vectors (N), on the inputs' device, and differentiable with
respect to the flow and weights through the Gauss-Newton steps (the RANSAC choice of
starting point is discrete).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, rotation_matrix_to_axis_angle

#: Ridge of the Gauss-Newton normal equations, relative to their mean diagonal: large
#: enough for float32 (eps 1.2e-7) to resolve, small enough not to slow convergence.
RIDGE = 1e-5
#: A step whose normal equations have a smallest eigenvalue below this share of the
#: largest leaves (part of) the rotation undetermined: the pair gets no answer.
MIN_CONDITION = 1e-5


@dataclass
class RotationFit:
    """Result of ``fit_rotation`` for B pairs.

    Attributes:
        rotvec: (B, 3) rotation vector of the relative rotation ``R_rel = R_first^T
            R_second``, radians. Convention: first camera frame, axes x right, y down, z
            forward; same as ``hmbench.geometry.matrix_to_rotvec``.
        coverage: (B,) in [0, 1], how well the weighted inliers (trusted vectors within
            ``tukey_c_px`` of the model) cover the image blocks (each block saturating at
            ``block_cap``); 1 for a fully explained image.
        evidence: (B,) the coverage all weighted vectors would give: the most any
            rotation could explain.
        determined: (B,) bool, False where the data cannot fix the rotation: fewer than
            ``min_inliers`` inliers, or normal equations that are singular, ill-conditioned
            or not finite (one textured spot, non-finite input). Callers answer NaN there.
    """

    rotvec: torch.Tensor
    coverage: torch.Tensor
    evidence: torch.Tensor
    determined: torch.Tensor


def bearings(points_px: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Unit viewing rays of pixels.

    Args:
        points_px: (B, N, 2) pixel coordinates (u, v).
        K: (B, 3, 3) intrinsics.

    Returns:
        (B, N, 3) unit vectors in the camera frame (x right, y down, z forward).
    """
    ones = torch.ones_like(points_px[..., :1])
    rays = torch.cat([points_px, ones], dim=-1) @ torch.linalg.inv(K).transpose(-1, -2)
    return rays / rays.norm(dim=-1, keepdim=True)


def triad(a1: torch.Tensor, c1: torch.Tensor, a2: torch.Tensor, c2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation ``M`` with ``M a1 = a2`` and ``M c1`` in the plane of ``a2, c2`` (TRIAD).

    Args:
        a1, c1, a2, c2: (..., 3) unit bearings: two rays in the first frame, their matches
            in the second.

    Returns:
        (..., 3, 3) rotation, and (...,) bool: False where either pair of rays is less than
        ~0.06 degrees apart, so that the rotation is not determined.
    """
    def frame(a, c):
        n = torch.linalg.cross(a, c)
        norm = n.norm(dim=-1, keepdim=True)
        t2 = n / norm.clamp_min(1e-12)
        return torch.stack([a, t2, torch.linalg.cross(a, t2)], dim=-1), norm.squeeze(-1) > 1e-3

    F1, ok1 = frame(a1, c1)
    F2, ok2 = frame(a2, c2)
    return F2 @ F1.transpose(-1, -2), ok1 & ok2


def reprojection_error_px(M: torch.Tensor, b1: torch.Tensor, target_px: torch.Tensor, K: torch.Tensor,
                          pivot_m: torch.Tensor | None = None, max_inverse_depth_m: float = 0.0,
                          scene_inverse_depth_m: float = 0.0) -> torch.Tensor:
    """(B, N) pixel distance between ``K M b1`` projected and ``target_px`` (B, N, 2).

    With ``pivot_m``, the camera also translates and each point's parallax is that of the
    scene at ``scene_inverse_depth_m``, or of its best inverse depth up to
    ``max_inverse_depth_m`` (see ``_project``). Rays that land behind the second camera
    get a large error (1e6 px).
    """
    ru, rv, front, _ = _project(M, b1, target_px, K, pivot_m, max_inverse_depth_m, scene_inverse_depth_m)
    e = torch.sqrt(ru * ru + rv * rv)
    return torch.where(front, e, torch.full_like(e, 1e6))


def _project(M: torch.Tensor, b1: torch.Tensor, target_px: torch.Tensor, K: torch.Tensor,
             pivot_m: torch.Tensor | None, max_inverse_depth_m: float, scene_inverse_depth_m: float = 0.0,
             X: torch.Tensor | None = None):
    """Residuals of the rotation ``M`` (B, 3, 3), optionally about a pivot, for B x N rays.

    Pivot model: the camera turns about a point ``pivot_m`` (B, 3) metres, in the first
    camera's frame (a head camera turns about the neck), so it also translates by
    ``t = (I - M) pivot``: a point at range ``1 / rho`` moves ``rho * t`` further, along its
    epipolar line. Either the whole scene sits at one assumed inverse depth
    ``scene_inverse_depth_m`` (1/m; a fronto-parallel plane, so the model stays a
    homography: ``rho = scene_inverse_depth_m * z`` for a unit ray with forward component
    ``z``; its numpy homography is ``hmbench.geometry.pivot_plane_homography``), or each
    point gets the ``rho`` in ``[0, max_inverse_depth_m]`` (1/m) that best explains its
    flow (one linearised step), so depth-dependent parallax is not an error.

    ``X``: (B, N, 3) ``b1 @ M^T`` when the caller has it already.

    Returns:
        ru, rv: (B, N) residual px (model minus target); front: (B, N) bool, the ray lands
        in front of the second camera; free: (B, N) bool, the point's ``rho`` is strictly
        inside its range (its residual along the epipolar line is absorbed), or None
        without a pivot.
    """
    fx, fy = K[:, 0, 0].unsqueeze(1), K[:, 1, 1].unsqueeze(1)
    cx, cy = K[:, 0, 2].unsqueeze(1), K[:, 1, 2].unsqueeze(1)
    if X is None:
        X = b1 @ M.transpose(-1, -2)  # rays in the second camera frame
    free = None
    if pivot_m is not None and (scene_inverse_depth_m > 0 or max_inverse_depth_m > 0):
        t = pivot_m - (M @ pivot_m.unsqueeze(-1)).squeeze(-1)  # (B, 3) metres
    if pivot_m is not None and scene_inverse_depth_m > 0:
        X = X + scene_inverse_depth_m * b1[..., 2:3] * t.unsqueeze(1)
    elif pivot_m is not None and max_inverse_depth_m > 0:
        z = X[..., 2]
        zs = torch.where(z > 1e-6, z, torch.ones_like(z))
        ru0 = fx * X[..., 0] / zs + cx - target_px[..., 0]
        rv0 = fy * X[..., 1] / zs + cy - target_px[..., 1]
        gu = fx * (t[:, 0:1] - X[..., 0] / zs * t[:, 2:3]) / zs  # d(u, v) / d rho at rho = 0
        gv = fy * (t[:, 1:2] - X[..., 1] / zs * t[:, 2:3]) / zs
        g2 = (gu * gu + gv * gv).clamp_min(1e-12)
        rho_free = -(ru0 * gu + rv0 * gv) / g2
        rho = rho_free.clamp(0.0, max_inverse_depth_m)
        free = (rho_free > 0) & (rho_free < max_inverse_depth_m)
        X = X + rho.detach().unsqueeze(-1) * t.unsqueeze(1)
    z = X[..., 2]
    front = z > 1e-6
    zs = torch.where(front, z, torch.ones_like(z))
    ru = fx * X[..., 0] / zs + cx - target_px[..., 0]
    rv = fy * X[..., 1] / zs + cy - target_px[..., 1]
    return ru, rv, front, free


def gauss_newton_step(
    M: torch.Tensor, b1: torch.Tensor, target_px: torch.Tensor, w: torch.Tensor, K: torch.Tensor, tukey_c_px: float,
    pivot_m: torch.Tensor | None = None, max_inverse_depth_m: float = 0.0, scene_inverse_depth_m: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One Tukey-reweighted Gauss-Newton step on SO(3) for the reprojection error.

    Args:
        M: (B, 3, 3) current ``R_rel^T`` (first-frame rays -> second-frame rays).
        b1: (B, N, 3) unit first-frame bearings.
        target_px: (B, N, 2) second-frame pixel positions (point + flow).
        w: (B, N) trust weights.
        K: (B, 3, 3) intrinsics.
        tukey_c_px: Tukey biweight cut-off, pixels.
        pivot_m, max_inverse_depth_m, scene_inverse_depth_m: the pivot model of ``_project``
            (None: pure rotation).

    Returns:
        (B, 3, 3) updated ``exp([delta]x) M``, unchanged where the step is not determined;
        (B,) bool, the step was determined (see ``_damped_solve``).
    """
    X = b1 @ M.transpose(-1, -2)  # rotated rays; the Jacobian is the rotation's (parallax varies slowly)
    ru, rv, front, free = _project(M, b1, target_px, K, pivot_m, max_inverse_depth_m, scene_inverse_depth_m, X=X)
    zs = torch.where(front, X[..., 2], torch.ones_like(X[..., 2]))
    a, b = X[..., 0] / zs, X[..., 1] / zs
    fx, fy = K[:, 0, 0].unsqueeze(1), K[:, 1, 1].unsqueeze(1)
    r2 = ((ru * ru + rv * rv) / tukey_c_px ** 2).clamp(max=1.0)  # (e / c)^2, no sqrt: smooth at e = 0
    wi = torch.where(front, w * (1.0 - r2) ** 2, torch.zeros_like(w))
    # d(u, v)/d(delta) for M <- exp([delta]x) M, delta a small rotation vector: the three
    # columns of the Jacobian, u rows then v rows, as (B, 3, 2N) (stacked along a leading
    # dimension: stacking (B, N) tensors along a last one is slow on the CPU).
    ab = a * b
    ju = [-ab * fx, (1.0 + a * a) * fx, -b * fx]
    jv = [-(1.0 + b * b) * fy, ab * fy, a * fy]
    if free is not None:
        # Where rho is free, motion along the epipolar line is absorbed by depth: only
        # the Jacobian's component across the line constrains the rotation.
        assert pivot_m is not None  # _project sets ``free`` only with a pivot
        t = pivot_m - (M @ pivot_m.unsqueeze(-1)).squeeze(-1)
        gu = fx * (t[:, 0:1] - a * t[:, 2:3]) / zs
        gv = fy * (t[:, 1:2] - b * t[:, 2:3]) / zs
        n = torch.sqrt(gu * gu + gv * gv).clamp_min(1e-12)
        nu, nv = (gu / n) * free, (gv / n) * free
        along = [u * nu + v * nv for u, v in zip(ju, jv)]
        ju = [u - nu * al for u, al in zip(ju, along)]
        jv = [v - nv * al for v, al in zip(jv, along)]
    J = torch.stack([torch.cat([u, v], dim=1) for u, v in zip(ju, jv)], dim=1)  # (B, 3, 2N)
    WJ = J * torch.cat([wi, wi], dim=1).unsqueeze(1)
    A = WJ @ J.transpose(1, 2)  # (B, 3, 3)
    g = (WJ @ torch.cat([ru, rv], dim=1).unsqueeze(-1)).squeeze(-1)  # (B, 3)
    delta, determined = _damped_solve(A, g)
    delta = torch.where(determined.view(-1, 1), delta, torch.zeros_like(delta))  # no step along a null direction
    return axis_angle_to_rotation_matrix(-delta) @ M, determined


def _damped_solve(A: torch.Tensor, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Solve the (B, 3, 3) normal equations ``A x = g`` (B, 3) without ever raising.

    A relative ridge (``RIDGE`` times the mean diagonal) keeps every system solvable in
    float32: one inlier or a single textured spot leave ``A`` rank deficient, and an
    absolute ridge of 1e-9 is below float32's resolution, so one such pair raised a
    singular-matrix error that lost its whole batch (and which pair did so depended on
    the CPU's rounding).

    Returns:
        x: (B, 3), zero where the system is unusable (no weight, not finite, not solved);
        determined: (B,) bool, False there and where ``A`` is ill-conditioned (its
        estimated smallest eigenvalue below ``MIN_CONDITION`` times the largest).
    """
    eye = torch.eye(3, dtype=A.dtype, device=A.device)
    scale = A.diagonal(dim1=-2, dim2=-1).mean(-1)
    usable = torch.isfinite(A).all(dim=(-2, -1)) & torch.isfinite(g).all(dim=-1) & (scale > 0)
    A = torch.where(usable.view(-1, 1, 1), A / scale.clamp_min(1e-30).view(-1, 1, 1), eye)  # mean diagonal 1
    g = torch.where(usable.view(-1, 1), g / scale.clamp_min(1e-30).view(-1, 1), torch.zeros_like(g))
    x, info = torch.linalg.solve_ex(A + RIDGE * eye, g)
    solved = (info == 0) & torch.isfinite(x).all(dim=-1)
    return torch.where(solved.view(-1, 1), x, torch.zeros_like(x)), usable & solved & (_conditioning(A) > MIN_CONDITION)


def _conditioning(A: torch.Tensor) -> torch.Tensor:
    """(B,) about ``lambda_min / lambda_max`` of symmetric positive semi-definite (B, 3, 3)
    ``A``, within a factor of 3, from arithmetic alone (an eigen-solver may fail to
    converge and raise): ``lambda_min ~ det / |adj A|_F`` and ``lambda_max ~ |A|_F``."""
    c0, c1, c2 = A[..., 0], A[..., 1], A[..., 2]
    adj = torch.stack([torch.linalg.cross(c1, c2), torch.linalg.cross(c2, c0), torch.linalg.cross(c0, c1)], dim=-2)
    det = (c0 * adj[..., 0, :]).sum(-1)
    norms = adj.flatten(-2).norm(dim=-1) * A.flatten(-2).norm(dim=-1)
    return det / norms.clamp_min(torch.finfo(A.dtype).tiny)


def fit_rotation(
    points_px: torch.Tensor,
    flow_px: torch.Tensor,
    weights: torch.Tensor,
    K: torch.Tensor,
    *,
    n_hypotheses: int = 64,
    ransac_threshold_px: float = 1.0,
    irls_iterations: int = 3,
    tukey_c_px: float = 1.5,
    uniforms: torch.Tensor | None = None,
    blocks: torch.Tensor | None = None,
    block_cap: float = 0.3,
    score_points: torch.Tensor | None = None,
    init_rotvec: torch.Tensor | None = None,
    pivot_m: torch.Tensor | None = None,
    max_inverse_depth_m: float = 0.0,
    scene_inverse_depth_m: float = 0.0,
    min_inliers: int = 3,
) -> RotationFit:
    """Robustly fit the relative camera rotation to flow vectors, for B pairs at once.

    Args:
        points_px: (B, N, 2) float, first-frame pixel coordinates (u, v).
        flow_px: (B, N, 2) float, pixel displacement first -> second at those points.
        weights: (B, N) float in [0, 1], trust in each vector; 0 excludes it.
        K: (B, 3, 3) float intrinsics (same for both frames).
        n_hypotheses: RANSAC minimal samples per pair (0: start from the identity).
        ransac_threshold_px: MSAC truncation of the hypothesis residual, pixels.
        irls_iterations: Tukey-weighted Gauss-Newton steps after RANSAC.
        tukey_c_px: Tukey biweight cut-off, pixels; also the final inlier threshold.
        uniforms: (2 * n_hypotheses,) or (B, 2 * n_hypotheses) numbers in [0, 1) that pick
            the minimal samples by inverse-CDF sampling of the weights; the same numbers
            give a pair the same samples whatever the batch. None: drawn with torch.rand.
        blocks: (N,) int64 image block of each point, for the coverage score; None: one
            block.
        block_cap: a block's score saturates when this fraction of its points are
            (weighted) inliers, so that a hypothesis wins by explaining many parts of the
            image rather than one large compact region (a hand, a toy).
        score_points: (S,) int64 indices of the vectors RANSAC scores hypotheses on (an
            evenly spread subset saves time; the refinement uses all); None: all.
        init_rotvec: (B, 3) rad, a rotation vector of ``R_rel`` to start the refinement
            from instead of RANSAC (when a good estimate is already known).
        pivot_m: (3,) or (B, 3) metres, the point the camera turns about, in its own frame
            (see ``_project``); None: a pure rotation about the camera centre.
        max_inverse_depth_m: with ``pivot_m``, the largest inverse depth (1/m) a point may
            take to explain its parallax; 0 turns the per-point depths off.
        scene_inverse_depth_m: with ``pivot_m``, one inverse depth (1/m) for the whole
            scene instead (0: none; use one of the two).
        min_inliers: fewer inliers than this leave the fit undetermined (two vectors fix a
            rotation; a third makes it checkable).

    Returns:
        A ``RotationFit``; rows whose weights are all zero come back as identity with no
        inliers. Never raises on degenerate data: such rows have ``determined`` False.
        Vectors with a non-finite point, flow or weight get weight 0 (a zero weight alone
        would not mask them: 0 * NaN is NaN).
    """
    B, N, _ = points_px.shape
    finite = torch.isfinite(points_px).all(-1) & torch.isfinite(flow_px).all(-1) & torch.isfinite(weights)
    points_px = torch.where(finite.unsqueeze(-1), points_px, torch.zeros_like(points_px))
    flow_px = torch.where(finite.unsqueeze(-1), flow_px, torch.zeros_like(flow_px))
    target = points_px + flow_px
    b1 = bearings(points_px, K)
    b2 = bearings(target, K)
    w = torch.where(finite, weights, torch.zeros_like(weights)).clamp_min(0.0)
    f_px = 0.5 * (K[:, 0, 0] + K[:, 1, 1])
    if blocks is None:
        blocks = torch.zeros(N, dtype=torch.int64, device=w.device)
    onehot = F.one_hot(blocks.to(w.device), int(blocks.max()) + 1).T.to(w.dtype)  # (nb, N)

    if pivot_m is not None:
        pivot_m = pivot_m.to(b1.dtype).expand(B, 3)
    rho = scene_inverse_depth_m if pivot_m is not None else 0.0
    if init_rotvec is not None:
        M = axis_angle_to_rotation_matrix(init_rotvec.to(b1.dtype)).transpose(-1, -2)
    elif n_hypotheses > 0:
        if uniforms is None:
            uniforms = torch.rand(2 * n_hypotheses, dtype=w.dtype, device=w.device)
        cdf = torch.cumsum(w.detach(), dim=1)
        u = uniforms.to(cdf.dtype).expand(B, 2 * n_hypotheses) * cdf[:, -1:]
        idx = torch.searchsorted(cdf, u.contiguous(), right=True).clamp(max=N - 1)
        pick = idx.unsqueeze(-1).expand(-1, -1, 3)
        s1, s2 = torch.gather(b1, 1, pick), torch.gather(b2, 1, pick)
        hyp, valid = triad(s1[:, 0::2], s1[:, 1::2], s2[:, 0::2], s2[:, 1::2])  # (B, H, 3, 3)
        sub = torch.arange(N, device=w.device) if score_points is None else score_points.to(w.device)
        lim = (0.5 * (ransac_threshold_px / f_px) ** 2).view(B, 1)
        ws = w[:, sub]
        if rho > 0:
            assert pivot_m is not None  # rho is 0 without a pivot
            hyp, valid, credit = _hypotheses_with_parallax(s1, s2, b1[:, sub], b2[:, sub], ws, lim, pivot_m, rho)
        else:
            # |b2 - M b1|^2 = 2 - 2 <M, b2 b1^T>: one matrix product gives every hypothesis's
            # residuals; the MSAC credit w * max(0, 1 - (1 - dot) / lim) is affine in dot.
            alpha = ws / lim
            outer = (b2[:, sub].unsqueeze(-1) * (b1[:, sub] * alpha.unsqueeze(-1)).unsqueeze(-2)).reshape(
                B, len(sub), 9)
            beta = (ws - alpha).unsqueeze(-1).expand(B, len(sub), n_hypotheses)
            credit = torch.baddbmm(beta, outer, hyp.reshape(B, n_hypotheses, 9).transpose(-1, -2)).clamp_(min=0.0)
        score = _coverage(credit, onehot[:, sub], block_cap)  # (B, H)
        best = torch.where(valid, score, torch.full_like(score, -1.0)).argmax(dim=1)
        M = hyp[torch.arange(B, device=hyp.device), best]
        eye = torch.eye(3, dtype=M.dtype, device=M.device).expand(B, 3, 3)
        M = torch.where(valid.any(dim=1).view(B, 1, 1), M, eye)
    else:
        M = torch.eye(3, dtype=b1.dtype, device=b1.device).expand(B, 3, 3)

    determined = torch.ones(B, dtype=torch.bool, device=w.device)
    for _ in range(irls_iterations):
        M, determined = gauss_newton_step(M, b1, target, w, K, tukey_c_px, pivot_m, max_inverse_depth_m,
                                          scene_inverse_depth_m)

    e = reprojection_error_px(M, b1, target, K, pivot_m, max_inverse_depth_m, scene_inverse_depth_m)
    inliers = (e < tukey_c_px) & (w > 0)
    determined = determined & (inliers.sum(dim=1) >= min_inliers) & torch.isfinite(M).all(dim=(-2, -1))
    coverage = _coverage((w * inliers).unsqueeze(-1), onehot, block_cap).squeeze(-1)
    evidence = _coverage(w.unsqueeze(-1), onehot, block_cap).squeeze(-1)
    empty = w.sum(dim=1) <= 0
    eye = torch.eye(3, dtype=M.dtype, device=M.device).expand(B, 3, 3)
    M = torch.where(empty.view(B, 1, 1), eye, M)
    R_rel = M.transpose(-1, -2)
    return RotationFit(rotvec=rotation_matrix_to_axis_angle(R_rel), coverage=coverage, evidence=evidence,
                       determined=determined)


def _hypotheses_with_parallax(s1: torch.Tensor, s2: torch.Tensor, b1: torch.Tensor, b2: torch.Tensor,
                              w: torch.Tensor, lim: torch.Tensor, pivot_m: torch.Tensor, rho: float):
    """RANSAC hypotheses and their MSAC credit under the pivot model with one scene depth.

    Each minimal sample's rotation is solved by TRIAD after taking the parallax of the
    previous solution out of its second-frame rays (two fixed-point steps from the pure
    rotation; the camera's translation depends only weakly on the rotation), and scored
    against rays predicted with the parallax, so that a rotation several pixels of
    parallax away from the pure-rotation answer can win.

    Args:
        s1, s2: (B, 2H, 3) sampled bearings, first and second frame, pairs interleaved.
        b1, b2: (B, S, 3) bearings scored; w: (B, S) their weights; lim: (B, 1) the MSAC
            limit on ``1 - dot``.
        pivot_m: (B, 3) metres; rho: inverse depth (1/m) of the scene.

    Returns:
        hyp: (B, H, 3, 3); valid: (B, H) bool; credit: (B, S, H).
    """
    a1, c1 = s1[:, 0::2], s1[:, 1::2]
    hyp, valid = triad(a1, c1, s2[:, 0::2], s2[:, 1::2])
    p = pivot_m.unsqueeze(1)  # (B, 1, 3)
    for _ in range(2):
        t = p - (hyp @ p.unsqueeze(-1)).squeeze(-1)  # (B, H, 3)
        a2 = F.normalize(s2[:, 0::2] - rho * a1[..., 2:3] * t, dim=-1)
        c2 = F.normalize(s2[:, 1::2] - rho * c1[..., 2:3] * t, dim=-1)
        hyp, valid = triad(a1, c1, a2, c2)
    t = p - (hyp @ p.unsqueeze(-1)).squeeze(-1)  # (B, H, 3)
    # The predicted ray is q = M b1 + rho z1 t (z1: b1's forward component); its cosine with
    # b2 from two matrix products, each (B, S, H): q.b2 = <M, b2 b1^T> + rho z1 (t.b2) and
    # |q|^2 = 1 + 2 rho z1 (b1.M^T t) + (rho z1)^2 |t|^2. The MSAC credit
    # w * max(0, 1 - (1 - dot) / lim) is affine in dot: alpha * dot + w - alpha.
    B, S = b1.shape[:2]
    H = hyp.shape[1]
    rz = rho * b1[..., 2:3]  # (B, S, 1)
    alpha = (w / lim).unsqueeze(-1)  # (B, S, 1)
    left = torch.cat([(b2.unsqueeze(-1) * b1.unsqueeze(-2)).reshape(B, S, 9), rz * b2], dim=-1) * alpha
    right = torch.cat([hyp.reshape(B, H, 9), t], dim=-1)  # (B, H, 12)
    mt = (hyp.transpose(-1, -2) @ t.unsqueeze(-1)).squeeze(-1)  # (B, H, 3): M^T t
    left2 = torch.cat([2.0 * rz * b1, rz * rz], dim=-1)  # (B, S, 4)
    right2 = torch.cat([mt, (t * t).sum(-1, keepdim=True)], dim=-1)  # (B, H, 4)
    inv_q = torch.bmm(left2, right2.transpose(1, 2)).add_(1.0).clamp_min_(1e-12).rsqrt_()
    credit = torch.bmm(left, right.transpose(1, 2)).mul_(inv_q).add_(w.unsqueeze(-1) - alpha).clamp_(min=0.0)
    return hyp, valid, credit


def _coverage(credit: torch.Tensor, onehot: torch.Tensor, cap: float) -> torch.Tensor:
    """(B, H) in [0, 1]: per-block inlier credit, saturated at ``cap`` of the block, averaged.

    Args:
        credit: (B, N, H) per-point inlier credit in [0, 1] for H hypotheses.
        onehot: (nb, N) block membership.
    """
    n = onehot.sum(dim=1).clamp_min(1.0).view(1, -1, 1)  # points per block
    per_block = (onehot @ credit) / (cap * n)  # (B, nb, H)
    return per_block.clamp(max=1.0).mean(dim=1)
