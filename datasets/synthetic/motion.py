"""The head-motion process: where a seated child's head camera points, frame by frame.

A head mostly holds still (fixating a toy, the partner, the room) with slow drift and
tremor, then turns to a new target with a smooth, bell-shaped (minimum-jerk) speed
profile whose peak grows with the amplitude like the main sequence of gaze shifts, up to
a few hundred deg/s. Nods are short down-up pitch oscillations. Targets differ in yaw,
pitch and roll at once, so turns are combined rotations. Tuned so that the default test
split's speeds, in 5° per Δt bins, are skewed like the paper's Table 1.

Convention: world axes x right, y down, z forward (towards the partner), origin at the
wearer's neutral eye position. ``R = Ry(yaw) Rx(pitch) Rz(roll)`` is camera-to-world;
positive yaw looks right, positive pitch looks up, positive roll tilts the image
clockwise. Angles in degrees unless a name says otherwise.

Every component draws from its own random stream and only ever forwards in time, so a
longer sequence starts with exactly the frames of a shorter one with the same seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Gaze regions: (probability, yaw range, pitch range) in degrees.
_REGIONS = {
    "table": (0.54, (-38.0, 38.0), (-55.0, -22.0)),
    "partner": (0.265, (-8.0, 8.0), (-2.0, 16.0)),
    "room": (0.195, (-95.0, 95.0), (-15.0, 20.0)),
}
_YAW_LIMIT_DEG = 100.0
_PITCH_LIMITS_DEG = (-62.0, 32.0)

# Fixations and turns.
_FIXATION_MEDIAN_S = 0.9
_FIXATION_SIGMA = 1.0         # log-normal spread of fixation durations
_SMALL_SHIFT_PROB = 0.3       # a re-fixation within the same region
_SMALL_SHIFT_DEG = 6.3
_PEAK_SPEED_MAX_DEG_S = 465.0  # main-sequence saturation of peak speed
_PEAK_SPEED_AMPLITUDE_DEG = 37.5
_PEAK_SPEED_SIGMA = 0.42      # log-normal spread of peak speed around the main sequence
_MIN_TURN_S = 0.12
_SLOW_TURN_PROB = 0.36
_SLOW_TURN_PEAK_DEG_S = (20.0, 130.0)
# Nods.
_NOD_RATE_HZ = 0.13
_NOD_AMPLITUDE_DEG = (3.0, 12.0)
_NOD_PERIOD_S = (0.35, 0.8)
# Drift and tremor (standard deviations in degrees, per axis yaw/pitch/roll).
_DRIFT_SIGMA_DEG = np.array([1.2, 0.9, 0.6])
_DRIFT_TIMESCALE_S = 1.5
_TREMOR_SIGMA_DEG = np.array([0.10, 0.10, 0.06])
_TREMOR_TIMESCALE_S = 0.03
# Translation: camera offset from the neck pivot (head frame), body sway, lean to the table.
_CAMERA_OFFSET_M = np.array([0.0, -0.10, 0.09])
_SWAY_SIGMA_M = np.array([0.015, 0.006, 0.015])
_SWAY_TIMESCALE_S = 2.5
_LEAN_M = 0.07


@dataclass(frozen=True)
class HeadMotion:
    """The head camera's pose at every frame of one sequence.

    Attributes:
        orientations: (N, 3, 3) float64 camera-to-world rotation matrices.
        positions_m: (N, 3) float64 camera centres in world coordinates, metres.
        fps: frame rate; frame ``i`` is at ``i / fps`` seconds.
        sway_m: (N, 3) float64 the body's sway, world metres (zeros without translation):
            what the torso carries (``body``), the head's lean to the table left out.
    """

    orientations: np.ndarray
    positions_m: np.ndarray
    fps: float
    sway_m: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return len(self.orientations)


def simulate_head_motion(n_frames: int, fps: float, seed_seq: np.random.SeedSequence,
                         translation: bool = True, speed_scale: float = 1.0,
                         fixation_scale: float = 1.0) -> HeadMotion:
    """Simulate ``n_frames`` frames of head motion at ``fps``.

    Args:
        n_frames: number of frames.
        fps: frame rate (frames per second).
        seed_seq: the sequence's seed; spawns one stream per component.
        translation: when False the camera centre stays at the origin (pure rotation).
        speed_scale: multiplies every gaze shift's peak speed (turns take longer or shorter).
        fixation_scale: multiplies every fixation's duration. Both 1 by default (the
            presets' statistics); the draws are the same whatever they are.
    """
    events_ss, nods_ss, drift_ss, tremor_ss, sway_ss = seed_seq.spawn(5)
    t = np.arange(n_frames) / fps
    duration = n_frames / fps
    angles = _gaze_shifts(t, duration, np.random.default_rng(events_ss), speed_scale, fixation_scale)
    angles[:, 1] += _nods(t, duration, np.random.default_rng(nods_ss))
    angles += smooth_noise(np.random.default_rng(drift_ss), n_frames, 3, _DRIFT_TIMESCALE_S * fps) * _DRIFT_SIGMA_DEG
    angles += smooth_noise(np.random.default_rng(tremor_ss), n_frames, 3, _TREMOR_TIMESCALE_S * fps) * _TREMOR_SIGMA_DEG
    orientations = euler_to_matrices(angles)
    if translation:
        sway = smooth_noise(np.random.default_rng(sway_ss), n_frames, 3, _SWAY_TIMESCALE_S * fps) * _SWAY_SIGMA_M
        lean = _LEAN_M * np.clip(-angles[:, 1] / 45.0, 0.0, 1.0)
        neck = sway + np.outer(lean, [0.0, 0.0, 1.0]) - _CAMERA_OFFSET_M
        positions = neck + orientations @ _CAMERA_OFFSET_M
    else:
        sway = np.zeros((n_frames, 3))
        positions = np.zeros((n_frames, 3))
    return HeadMotion(orientations=orientations, positions_m=positions, fps=float(fps), sway_m=sway)


def pair_speeds_deg_s(orientations: np.ndarray, frame0: np.ndarray, frame1: np.ndarray, dt_s: float) -> np.ndarray:
    """(P,) float64 deg/s: angle of ``R[frame0]^T R[frame1]`` over ``dt_s``, for P pairs.

    Args:
        orientations: (N, 3, 3) camera-to-world rotations.
        frame0, frame1: (P,) int frame indices.
    """
    Ra, Rb = orientations[frame0], orientations[frame1]
    trace = np.einsum("pij,pij->p", Ra, Rb)  # trace(Ra^T Rb)
    angle = np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))
    return np.degrees(angle) / dt_s


def euler_to_matrices(angles_deg: np.ndarray) -> np.ndarray:
    """(N, 3) yaw, pitch, roll in degrees -> (N, 3, 3) ``Ry(yaw) Rx(pitch) Rz(roll)``.

    Convention: see the module docstring (y down, so positive pitch looks up).
    """
    a = np.radians(angles_deg)
    cy, sy = np.cos(a[:, 0]), np.sin(a[:, 0])
    cp, sp = np.cos(a[:, 1]), np.sin(a[:, 1])
    cr, sr = np.cos(a[:, 2]), np.sin(a[:, 2])
    n = len(a)
    Ry = np.zeros((n, 3, 3))
    Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 1, 1], Ry[:, 2, 0], Ry[:, 2, 2] = cy, sy, 1.0, -sy, cy
    Rx = np.zeros((n, 3, 3))
    # Positive pitch looks up (towards -y): z axis -> (0, -sin, cos).
    Rx[:, 0, 0], Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = 1.0, cp, sp, -sp, cp
    Rz = np.zeros((n, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = cr, -sr, sr, cr, 1.0
    return Ry @ Rx @ Rz


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk position profile ``10 τ³ - 15 τ⁴ + 6 τ⁵`` for τ clipped to [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def smooth_noise(rng: np.random.Generator, n: int, channels: int, timescale_frames: float) -> np.ndarray:
    """(n, channels) float64 Gaussian-filtered white noise with unit standard deviation.

    The value at frame ``i`` depends only on draws ``i .. i + kernel``, so longer outputs
    extend shorter ones with the same generator state.
    """
    sigma = max(float(timescale_frames), 0.3)
    half = int(np.ceil(3.0 * sigma))
    x = np.arange(-half, half + 1)
    kernel = np.exp(-0.5 * (x / sigma) ** 2)
    kernel /= np.sqrt(np.sum(kernel ** 2))
    white = rng.standard_normal((n + 2 * half, channels))
    return np.stack([np.convolve(white[:, c], kernel, mode="valid") for c in range(channels)], axis=1)


def _sample_target(rng: np.random.Generator, region: str) -> np.ndarray:
    _, (y0, y1), (p0, p1) = _REGIONS[region]
    roll = rng.normal(0.0, 3.0) if rng.random() > 0.1 else rng.normal(0.0, 12.0)
    return np.array([rng.uniform(y0, y1), rng.uniform(p0, p1), roll])


def _gaze_shifts(t: np.ndarray, duration: float, rng: np.random.Generator, speed_scale: float = 1.0,
                 fixation_scale: float = 1.0) -> np.ndarray:
    """(N, 3) yaw, pitch, roll of fixations joined by minimum-jerk turns."""
    names = list(_REGIONS)
    probs = np.array([_REGIONS[r][0] for r in names])
    region = "partner"
    current = _sample_target(rng, region)
    starts, lengths, froms, tos = [], [], [], []
    time = rng.uniform(0.0, 1.0)
    while time < duration:
        time += _FIXATION_MEDIAN_S * float(np.exp(rng.normal(0.0, _FIXATION_SIGMA))) * fixation_scale
        if rng.random() < _SMALL_SHIFT_PROB:
            target = current + rng.normal(0.0, _SMALL_SHIFT_DEG, 3) * np.array([1.0, 1.0, 0.4])
        else:
            region = names[int(rng.choice(len(names), p=probs))]
            target = _sample_target(rng, region)
        target[0] = np.clip(target[0], -_YAW_LIMIT_DEG, _YAW_LIMIT_DEG)
        target[1] = np.clip(target[1], *_PITCH_LIMITS_DEG)
        target[2] = np.clip(target[2], -20.0, 20.0)
        amplitude = float(np.linalg.norm(target - current))
        if rng.random() < _SLOW_TURN_PROB:  # following a toy or a hand: slow and smooth
            peak = rng.uniform(*_SLOW_TURN_PEAK_DEG_S)
        else:
            peak = _PEAK_SPEED_MAX_DEG_S * (1.0 - np.exp(-amplitude / _PEAK_SPEED_AMPLITUDE_DEG))
            peak *= float(np.exp(rng.normal(0.0, _PEAK_SPEED_SIGMA)))
        peak *= speed_scale
        length = max(_MIN_TURN_S, 1.875 * amplitude / max(peak, 1e-6))
        starts.append(time)
        lengths.append(length)
        froms.append(current)
        tos.append(target)
        time += length
        current = target
    if not starts:
        return np.tile(current, (len(t), 1))
    starts_a, lengths_a = np.array(starts), np.array(lengths)
    froms_a, tos_a = np.array(froms), np.array(tos)
    k = np.searchsorted(starts_a, t, side="right") - 1  # the last turn that started at or before t
    before = k < 0
    k = np.maximum(k, 0)
    s = minimum_jerk((t - starts_a[k]) / lengths_a[k])[:, None]
    out = froms_a[k] + (tos_a[k] - froms_a[k]) * s
    out[before] = froms_a[0]
    return out


def _nods(t: np.ndarray, duration: float, rng: np.random.Generator) -> np.ndarray:
    """(N,) pitch offsets in degrees: occasional down-up nods of one or two cycles."""
    pitch = np.zeros(len(t))
    time = rng.exponential(1.0 / _NOD_RATE_HZ)
    while time < duration:
        amplitude = rng.uniform(*_NOD_AMPLITUDE_DEG)
        period = rng.uniform(*_NOD_PERIOD_S)
        cycles = 1 + int(rng.random() < 0.4)
        i0, i1 = np.searchsorted(t, [time, time + cycles * period])
        phase = (t[i0:i1] - time) / period
        pitch[i0:i1] -= amplitude * 0.5 * (1.0 - np.cos(2.0 * np.pi * phase))
        time += cycles * period + rng.exponential(1.0 / _NOD_RATE_HZ)
    return pitch
