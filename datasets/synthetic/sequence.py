"""One synthetic sequence (one "video"): its head motion, body, hands, partner and effects, and its frames.

A sequence is fixed by the configuration, the split and its index. What does not depend
on resolution (motion, hand tracks, effect parameters) is computed once; textures and the
camera are built per output resolution (``FrameRenderer``), and any frame can be rendered
on its own, always to the same pixels.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from functools import cached_property
from typing import Any

import numpy as np

from hmbench.pair import Camera
from hmbench_datasets.synthetic import body, effects, hands, scene, variation
from hmbench_datasets.synthetic.config import SyntheticConfig
from hmbench_datasets.synthetic.motion import HeadMotion, simulate_head_motion
from hmbench_datasets.synthetic.render import Layer, LayerStack

SPLIT_CODES = {"train": 0, "test": 1}
# Random streams of a sequence (the last entry of their spawn key). New ones go at the end,
# so the existing streams (and the presets' frames) stay as they are.
_MOTION, _SCENE, _HANDS, _PARTNER, _EFFECTS, _SPRITES, _NOISE, _VARY, _BODY = range(9)
_HAND_SPRITE_HEIGHT = 0.9  # sprite texture height / rendered image height


def stream(cfg: SyntheticConfig, split: str, index: int, purpose: int, *more: int) -> np.random.SeedSequence:
    """The seed of one random stream of one sequence."""
    return np.random.SeedSequence(cfg.seed, spawn_key=(SPLIT_CODES[split], index, purpose, *more))


class SyntheticSequence:
    """One continuous recording of ``n_frames`` frames.

    Args:
        cfg: the dataset configuration.
        split: ``"train"`` or ``"test"``.
        index: the sequence's number within its split.
        n_frames: length in frames.
    """

    def __init__(self, cfg: SyntheticConfig, split: str, index: int, n_frames: int) -> None:
        self.cfg, self.split, self.index, self.n_frames = cfg, split, index, n_frames
        self.name = f"{split}/s{index}"
        self._renderers: dict[tuple[int, int], FrameRenderer] = {}

    def rng(self, purpose: int, *more: int) -> np.random.Generator:
        return np.random.default_rng(stream(self.cfg, self.split, self.index, purpose, *more))

    @cached_property
    def variation(self) -> variation.Variation | None:
        """This sequence's own settings with ``cfg.vary`` (``variation.draw``), else None."""
        if not self.cfg.vary:
            return None
        return variation.draw(self.cfg, stream(self.cfg, self.split, self.index, _VARY))

    def setting(self, name: str):
        """``fov_deg``, ``toys``, ``partner``, ``hand_count``, ``hand_scale``, ``hand_speed`` or
        ``hand_anchor`` of this sequence: its drawn value with ``vary``, else the configuration's."""
        return getattr(self.variation if self.variation is not None else self.cfg, name)

    @property
    def fov_deg(self) -> float:
        """Horizontal field of view of this sequence's camera, degrees."""
        return float(self.setting("fov_deg"))

    @cached_property
    def motion(self) -> HeadMotion:
        """The head camera's pose at every frame."""
        v = self.variation
        scales = {} if v is None else {"speed_scale": v.speed_scale, "fixation_scale": v.fixation_scale}
        return simulate_head_motion(self.n_frames, self.cfg.fps, stream(self.cfg, self.split, self.index, _MOTION),
                                    translation=self.cfg.translation, **scales)

    @property
    def body_anchored(self) -> bool:
        """True when this sequence's hands are anchored to the body and the world (``hand_anchor=body``)."""
        return self.setting("hand_anchor") == "body"

    @cached_property
    def hand_tracks(self) -> hands.HandTracks:
        slots = self.setting("hand_count") if self.cfg.hands else 0
        return hands.simulate_tracks(self.n_frames, self.cfg.fps, self.rng(_HANDS), slots,
                                     scale=self.setting("hand_scale"), speed=self.setting("hand_speed"),
                                     exit_margin=body.EXIT_MARGIN if self.body_anchored else 0.0)

    @cached_property
    def torso(self) -> body.Torso:
        """The wearer's torso, turning slowly after the head (``body.simulate_torso``)."""
        return body.simulate_torso(self.motion, self.rng(_BODY, 0))

    @cached_property
    def hand_anchors(self) -> body.HandAnchors | None:
        """Each hand slot's reference view per frame with ``hand_anchor=body``, else None."""
        if not self.body_anchored:
            return None
        held_up = body.held_up_spells(self.hand_tracks, self.cfg.fps, self.rng(_BODY, 1))
        return body.hand_anchors(self.motion, self.torso, self.hand_tracks, held_up)

    @cached_property
    def partner_motion(self) -> tuple[np.ndarray, np.ndarray]:
        """The partner's rigid motion per frame: ((N, 3, 3) rotation, (N, 3) translation in metres)."""
        return scene.partner_rigid_motions(scene.partner_poses(self.n_frames, self.cfg.fps, self.rng(_PARTNER)))

    @cached_property
    def effect_params(self) -> effects.EffectParams:
        c, v = self.cfg, self.variation
        strengths: dict[str, Any] = {} if v is None else {
            "noise_sigma": (v.noise_sigma, v.noise_sigma), "jpeg_quality": (v.jpeg_quality, v.jpeg_quality),
            "gain_amplitude": v.gain_amplitude, "exposure_fraction": v.exposure_fraction}
        return effects.simulate_effects(self.motion.orientations, c.fps, self.rng(_EFFECTS), blur=c.blur,
                                        exposure=c.exposure, noise=c.noise, compression=c.compression, **strengths)

    def renderer(self, width: int, height: int) -> FrameRenderer:
        """The renderer of this sequence at ``width x height`` (built once, then reused)."""
        key = (width, height)
        if key not in self._renderers:
            self._renderers[key] = FrameRenderer(self, width, height)
        return self._renderers[key]


class FrameRenderer:
    """Renders the frames of one sequence at one output resolution.

    Layers, in painter's order: six room faces, the partner (if any), the table, then one
    layer per hand slot and sprite variant (screen-space sprites, or world planes with
    ``hand_anchor=body``).
    """

    def __init__(self, sequence: SyntheticSequence, width: int, height: int) -> None:
        cfg = sequence.cfg
        self.sequence, self.width, self.height = sequence, width, height
        self.camera = Camera.from_fov(width, height, sequence.fov_deg)
        # Textures are drawn at ``supersample`` times the detail a frame resolves; the layer
        # stack area-averages them back down (anti-aliasing, see ``render``).
        focal_render = self.camera.fx * cfg.supersample
        look = None if sequence.variation is None else sequence.variation.look
        planes = scene.build_planes(cfg.preset, lambda part: sequence.rng(_SCENE, zlib.crc32(part.encode())),
                                    focal_render, sequence.setting("toys"), sequence.setting("partner"), look)
        self.planes = planes
        hand_scale = max(1.0, sequence.setting("hand_scale"))
        sprite_px = int(round(_HAND_SPRITE_HEIGHT * height * cfg.supersample * hand_scale))
        has_hands = sequence.hand_tracks.visible.size > 0
        self.sprites = hands.make_sprites(sequence.rng(_SPRITES), sprite_px) if has_hands else []
        # An opaque alpha blends the table's edges over the floor; the room's faces tile the view.
        layers = [Layer(p.texture, _opaque(p.texture) if p.name == "table" else p.alpha, perspective=True)
                  for p in planes]
        n_slots = sequence.hand_tracks.visible.shape[1]
        # Hand layers: slot-major, so a later slot is drawn over an earlier one.
        self.hand_layer_of = {}
        for slot in range(n_slots):
            for v, sprite in enumerate(self.sprites):
                self.hand_layer_of[(slot, v)] = len(layers)
                layers.append(Layer(sprite.texture, sprite.alpha, perspective=sequence.body_anchored))
        self._hand_layer = np.zeros((n_slots, len(self.sprites)), np.int64)  # (slot, variant) -> layer
        for (slot, v), layer in self.hand_layer_of.items():
            self._hand_layer[slot, v] = layer
        self.layers = LayerStack(layers, prefilter_factor=cfg.supersample)
        # Per plane, texel -> world as a (3, 3) [axis_u, axis_v, origin]; the partner's
        # changes every frame, so it is worked out for all frames at once.
        self._basis = np.array([np.stack([p.axis_u_m, p.axis_v_m, p.origin_m], axis=1)
                                for p in planes]).reshape(-1, 3, 3)
        self._moving = [k for k, p in enumerate(planes) if p.moves]
        self._moving_basis = np.zeros((sequence.n_frames, len(self._moving), 3, 3))
        if self._moving:
            Rp, tp = sequence.partner_motion
            pivot_origin = np.stack([np.zeros(3), np.zeros(3), scene.PARTNER_PIVOT_M], axis=1)
            pivot_relative = self._basis[self._moving] - pivot_origin
            self._moving_basis = Rp[:, None] @ pivot_relative
            self._moving_basis[:, :, :, 2] += scene.PARTNER_PIVOT_M + tp[:, None]
        self._K = self.camera.K
        self._absent = np.full((len(layers), 3, 3), np.nan)
        n = len(self.layers)
        self.is_hand = np.zeros(n, bool)
        self.is_hand[len(planes):] = True
        room = {"wall-front", "wall-back", "wall-left", "wall-right", "floor", "ceiling"}
        self.groups = np.array([0 if p.name in room else 1 + i for i, p in enumerate(planes)]
                               + [100 + slot for slot in range(n_slots) for _ in self.sprites], dtype=np.int64)
        params = sequence.effect_params
        self.noise_pool: effects.NoisePool | None = None
        if params.noise_sigma is not None:
            assert params.noise_offset is not None  # drawn with the sigma (simulate_effects)
            self.noise_pool = effects.noise_pool(params.noise_sigma, width, height,
                                                 sequence.rng(_NOISE, width, height), params.noise_offset)

    def homographies(self, frame: int) -> np.ndarray:
        """(L, 3, 3) texel -> output pixel per layer at ``frame``; NaN for layers not shown."""
        return self.homographies_batch([frame])[0]

    def homographies_batch(self, frames: Sequence[int]) -> np.ndarray:
        """(B, L, 3, 3) ``homographies`` of several frames, the planes' worked out at once."""
        seq = self.sequence
        idx = np.asarray(frames, dtype=np.int64)
        R = seq.motion.orientations[idx]
        c = seq.motion.positions_m[idx]
        out = np.repeat(self._absent[None], len(idx), axis=0)
        basis = np.repeat(self._basis[None], len(idx), axis=0)
        if self._moving:
            basis[:, self._moving] = self._moving_basis[idx]
        KRt = self._K @ R.transpose(0, 2, 1)                   # (B, 3, 3)
        n = basis.shape[1]
        out[:, :n] = KRt[:, None] @ basis
        out[:, :n, :, 2] -= (KRt @ c[:, :, None])[:, None, :, 0]
        tracks = seq.hand_tracks
        b, slot = np.nonzero(tracks.visible[idx])
        if b.size:
            frame = idx[b]
            variant = tracks.variant[frame, slot]
            anchors = seq.hand_anchors
            if anchors is None:
                out[b, self._hand_layer[slot, variant]] = hands.sprite_homographies(
                    self.sprites, variant, tracks.pose[frame, slot], self.width, self.height)
            else:
                out[b, self._hand_layer[slot, variant]] = body.hand_homographies(
                    self.sprites, variant, tracks.pose[frame, slot], anchors.rotation[frame, slot],
                    anchors.centre_m[frame, slot], self._K, R[b], c[b], self.width, self.height)
        return out

    def render(self, frame: int, with_labels: bool = False,
               homographies: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """(H, W, 3) uint8 RGB frame as recorded (effects applied) and optionally its (H, W) labels.

        ``homographies`` may pass in ``self.homographies(frame)`` when the caller has it.
        """
        return self.render_frames([frame], with_labels, None if homographies is None else [homographies])[0]

    def render_frames(self, frames: Sequence[int], with_labels: bool = False,
                      homographies: Sequence[np.ndarray] | None = None) -> list[tuple[np.ndarray, np.ndarray | None]]:
        """``render`` for several frames, each to the same pixels as on its own.

        All frames are drawn first, then all get their imaging effects: each stage's
        textures and codec state stay in the CPU caches, which makes a batch of 16 frames
        about 15% faster than rendering them one by one.
        """
        if not len(frames):
            return []
        Gs = list(self.homographies_batch(frames)) if homographies is None else homographies
        drawn = self.layers.render_batch(Gs, self.width, self.height, with_labels)
        params = self.sequence.effect_params
        out = []
        for f, (image, labels) in zip(frames, drawn):
            assert image is not None  # render_batch draws the image unless told not to
            out.append((effects.apply_effects(image, f, params, self.camera.fx, self.noise_pool), labels))
        return out

    def render_labels(self, homographies: np.ndarray) -> np.ndarray:
        """(H, W) uint8 labels of the frame with these (L, 3, 3) homographies, without drawing its pixels.

        The same labels as ``render(..., with_labels=True)`` gives.
        """
        labels = self.layers.render_batch([homographies], self.width, self.height, with_labels=True,
                                          with_image=False)[0][1]
        assert labels is not None  # asked for
        return labels


def _opaque(texture: np.ndarray) -> np.ndarray:
    """(h, w) uint8 alpha of 255 for an (h, w, 3) texture."""
    return np.full(texture.shape[:2], 255, np.uint8)
