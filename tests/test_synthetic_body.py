"""The synthetic wearer's body (``hand_anchor=body``): a torso that turns after the head and
less, hands that stay with the torso or the world during head turns, objects held up to the
face that move with the head, exact flow on all of them, and the option itself.
"""

import numpy as np
import pytest

from hmbench.errors import HmbenchError
from hmbench.protocol import PAPER
from hmbench_datasets.synthetic import body, hands, variation
from hmbench_datasets.synthetic.config import parse_arg
from hmbench_datasets.synthetic.dataset import SyntheticDataset
from hmbench_datasets.synthetic.motion import HeadMotion, euler_to_matrices, minimum_jerk
from tests.test_synthetic_truth import hand_warp_error

FPS = 30.0


def _turn(yaw_deg: float, n: int = 240, start: int = 15, frames: int = 9) -> HeadMotion:
    """A head that holds still, turns by ``yaw_deg`` in ``frames`` frames (minimum jerk), holds again."""
    yaw = yaw_deg * minimum_jerk((np.arange(n) - start) / frames)
    R = euler_to_matrices(np.stack([yaw, np.zeros(n), np.zeros(n)], axis=1))
    return HeadMotion(orientations=R, positions_m=np.zeros((n, 3)), fps=FPS, sway_m=np.zeros((n, 3)))


def test_the_torso_turns_after_the_head_by_less_and_not_at_all_for_small_turns():
    for seed in range(5):
        big = body.simulate_torso(_turn(80.0), np.random.default_rng(seed))
        lag = int(round(big.lag_s * FPS))
        assert np.all(big.yaw_deg[:15 + lag] == 0.0)                      # it starts after the head
        final = big.fraction * (80.0 - big.dead_zone_deg)
        assert big.yaw_deg[-1] == pytest.approx(final, rel=0.02)          # a share of the head's yaw
        assert 0.0 < big.yaw_deg.max() <= final + 1e-9 < 80.0
        head_speed = np.abs(np.diff(body.head_yaw_deg(_turn(80.0).orientations))).max()
        assert np.abs(np.diff(big.yaw_deg)).max() < 0.5 * head_speed       # and more slowly
        small = body.simulate_torso(_turn(0.9 * body.TORSO_DEAD_ZONE_DEG[0]), np.random.default_rng(seed))
        assert np.all(small.yaw_deg == 0.0)                                # head on trunk


def test_torso_draws_lie_in_their_ranges():
    for seed in range(20):
        t = body.simulate_torso(_turn(60.0), np.random.default_rng(seed))
        assert body.TORSO_LAG_S[0] <= t.lag_s <= body.TORSO_LAG_S[1]
        assert body.TORSO_FRACTION[0] <= t.fraction <= body.TORSO_FRACTION[1]
        assert body.TORSO_DEAD_ZONE_DEG[0] <= t.dead_zone_deg <= body.TORSO_DEAD_ZONE_DEG[1]


@pytest.fixture(scope="module")
def lab():
    return SyntheticDataset("lab:effects=0:test_pairs=3000")


def test_a_hand_held_up_to_the_face_is_drawn_where_the_screen_hand_would_be(lab):
    """Fully held up, a hand's reference view is the camera's own: its world plane projects
    exactly onto the screen-space sprite of the same pose (the homographies agree up to scale)."""
    seq = lab.sequences("test")[0]
    anchors, tracks = seq.hand_anchors, seq.hand_tracks
    frames, slots = np.nonzero((anchors.held_up == 1.0) & tracks.visible)
    assert len(frames) > 10
    renderer = seq.renderer(128, 128)
    sel = slice(0, None, max(1, len(frames) // 20))
    f, s = frames[sel], slots[sel]
    variant = tracks.variant[f, s]
    world = body.hand_homographies(renderer.sprites, variant, tracks.pose[f, s], anchors.rotation[f, s],
                                   anchors.centre_m[f, s], renderer.camera.K, seq.motion.orientations[f],
                                   seq.motion.positions_m[f], 128, 128)
    screen = hands.sprite_homographies(renderer.sprites, variant, tracks.pose[f, s], 128, 128)
    assert not body._PARTNER_VARIANTS[variant].any()
    np.testing.assert_allclose(world / world[:, 2:3, 2:3], screen, rtol=1e-9, atol=1e-9)


def _anchor_px(seq, renderer, f, s):
    """Where slot ``s``'s sprite anchor (its palm) is drawn at frame ``f``, in pixels."""
    G = renderer.homographies(f)[renderer.hand_layer_of[(s, int(seq.hand_tracks.variant[f, s]))]]
    sprite = renderer.sprites[int(seq.hand_tracks.variant[f, s])]
    p = G @ np.array([*sprite.anchor_px, 1.0])
    return p[:2] / p[2]


def test_in_a_head_turn_a_holding_hand_stays_with_the_body_not_with_the_camera():
    """Frames where a wearer's hand holds still (its track pose barely moves) while the head
    turns fast: with the body the hand streams through the image like the world, on screen it
    stays put."""
    results = {}
    for anchor in ("body", "screen"):
        seq = SyntheticDataset(f"lab:effects=0:hand_anchor={anchor}").sequences("test")[0]
        renderer, tracks, R = seq.renderer(128, 128), seq.hand_tracks, seq.motion.orientations
        turn = np.degrees(np.arccos(np.clip((np.einsum("nij,nij->n", R[:-1], R[1:]) - 1) / 2, -1, 1)))
        moved = []
        for s in range(tracks.visible.shape[1]):
            still = np.linalg.norm(np.diff(tracks.pose[:, s, :2], axis=0), axis=1) < 0.003
            wearer = ~body._PARTNER_VARIANTS[tracks.variant[:-1, s]]
            ok = tracks.visible[:-1, s] & tracks.visible[1:, s] & still & wearer & (turn > 3.0)
            if seq.hand_anchors is not None:
                ok &= seq.hand_anchors.held_up[:-1, s] == 0.0
            for f in np.flatnonzero(ok)[:30]:
                moved.append(np.linalg.norm(_anchor_px(seq, renderer, f + 1, s) - _anchor_px(seq, renderer, f, s))
                             / (turn[f] * renderer.camera.fx * np.pi / 180))
        assert len(moved) >= 8, anchor
        results[anchor] = np.median(moved)
    # Image motion per degree of head turn, in units of the focal length's degree (the body's
    # hands, near the camera, add the parallax of a head turning about the neck to the world's).
    assert results["screen"] < 0.2 < 0.5 < results["body"] < 3.0, results


def test_body_anchored_hands_have_exact_flow_held_up_or_not(lab):
    """Where a hand is in both frames, the exact flow carries it from one to the other, and
    clearly better than the flow one pixel off (a hand near the camera is magnified and seen
    in perspective, so resampling leaves more error than on a screen-space sprite)."""
    seq = lab.sequences("test")[0]
    visible, held = seq.hand_tracks.visible.any(axis=1), (seq.hand_anchors.held_up > 0).any(axis=1)
    both = visible[:-5] & visible[5:]
    checked = {"held": 0, "body": 0}
    for kind, frames in (("held", np.flatnonzero(both & held[:-5])), ("body", np.flatnonzero(both & ~held[:-5]))):
        for index in frames[::max(1, len(frames) // 12)][:12]:
            pair = lab.pair("test", PAPER, int(index))
            error = hand_warp_error(pair, min_px=150)
            if error is None:
                continue
            assert error < 6.0, index
            for shift in (-1.0, 1.0):
                assert error < 0.6 * hand_warp_error(pair, min_px=150, shift_px=shift), (index, shift)
            checked[kind] += 1
    assert checked["held"] >= 2 and checked["body"] >= 3, checked


def test_held_up_spells_are_short_and_rare():
    for seq in SyntheticDataset("lab").sequences("train") + SyntheticDataset("lab").sequences("test"):
        share = body.held_up_share(seq.hand_anchors.held_up, seq.hand_tracks.visible)
        assert 0.0 < share < 0.06, (seq.name, share)
        held = seq.hand_anchors.held_up.max(axis=1) > 0
        runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], held.astype(int), [0]]))))[::2]
        assert runs.max() <= (body.HELD_UP_S[1] + 0.1) * FPS


def test_hand_anchor_is_an_option_of_every_preset_and_keys_the_fingerprint():
    assert parse_arg(None).hand_anchor == "body"
    for preset in ("lab", "textured", "blank"):
        cfg = parse_arg(f"{preset}:hand_anchor=screen")
        assert cfg.hand_anchor == "screen" and cfg.preset == preset
    assert SyntheticDataset("lab").fingerprint() != SyntheticDataset("lab:hand_anchor=screen").fingerprint()
    assert SyntheticDataset("lab").version == "3"
    with pytest.raises(HmbenchError, match="hand_anchor must be body or screen") as err:
        parse_arg("lab:hand_anchor=world")
    assert "hand_anchor" in err.value.hint


def test_the_varied_preset_draws_the_body_mostly_and_an_explicit_anchor_pins_it():
    cfg, pinned = parse_arg("varied"), parse_arg("varied:hand_anchor=screen")
    assert pinned.pinned == ("hand_anchor",)
    draws = [variation.draw(cfg, np.random.SeedSequence(k)) for k in range(200)]
    share = np.mean([d.hand_anchor == "body" for d in draws])
    assert 0.75 < share < 0.95, share
    for k, free in enumerate(draws[:20]):
        fixed = variation.draw(pinned, np.random.SeedSequence(k))
        assert fixed.hand_anchor == "screen"
        assert fixed.summary() | {"hand_anchor": free.hand_anchor} == free.summary()  # nothing else moves
    seqs = SyntheticDataset("varied:train_pairs=900:test_pairs=60:sequence_pairs=60").sequences("train")
    assert {s.body_anchored for s in seqs} == {True, False}
