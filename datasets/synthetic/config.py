"""The synthetic dataset's configuration: presets, the ``PRESET:key=value`` grammar, validation.

The text after ``synthetic:`` on the command line is parsed here, for example
``textured:hands=0:effects=0`` or ``lab:seed=7:test_pairs=2000``. Every option that
changes the pairs is part of ``SyntheticConfig.to_dict()`` and so of the fingerprint.

The ``varied`` preset (``vary=1``) draws each sequence's camera, effects, scene, textures
and head-motion statistics on its own (``variation``), for training estimators that must
transfer to real cameras.
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass
from typing import Any

from hmbench.errors import HmbenchError

PRESETS = ("lab", "textured", "blank", "varied")
DEFAULT_PRESET = "lab"
EFFECTS = ("noise", "blur", "exposure", "compression")
# What a preset changes from the SyntheticConfig defaults (which are the lab's).
PRESET_DEFAULTS: dict[str, dict[str, Any]] = {
    "lab": {},
    "textured": {"toys": 14},
    "blank": {"toys": 2, "partner": False},
    "varied": {"vary": True, "sequence_pairs": 600},
}
# With ``vary``, these fields are drawn per sequence unless the user gives them explicitly
# (then they are pinned, the same for every sequence; see ``SyntheticConfig.pinned``).
PINNABLE = ("fov_deg", "toys", "partner", "hand_count", "hand_scale", "hand_speed", "hand_anchor")
HAND_ANCHORS = ("body", "screen")


@dataclass(frozen=True)
class SyntheticConfig:
    """Everything that determines the synthetic pairs (``cache`` aside, which only saves time).

    Attributes:
        preset: scene look: ``lab`` (white drapes, toys, a partner), ``textured`` (rich
            texture everywhere, the easy case), ``blank`` (almost no texture, the hard case)
            or ``varied`` (``vary`` on: every sequence draws its own look and settings).
        seed: master seed; sequences, scenes, hands and effects derive their seeds from it.
        train_pairs, test_pairs: split sizes at the paper's protocol (frame step 5, stride 1);
            they fix the sequences' lengths in frames (pairs + 5).
        fov_deg: horizontal field of view of the head camera, degrees.
        fps: camera frame rate; ``dt = frame_step / fps``.
        translation: the camera sits on the forehead, off the neck's pivot, and the body
            sways: small head translation that gives parallax against the near table.
        hands: render hands; ``hand_count`` at most at once, sized by ``hand_scale`` and
            moving at ``hand_speed`` times their default speed.
        hand_anchor: where hands live. ``body`` (the default): the wearer's hands are
            anchored to a torso that turns slowly after the head, the partner's in the
            world, and an object held up to the face moves with the head for short spells
            (``body``); a head turn moves them as it moves the world. ``screen``: every
            hand lives in screen space and so turns with the head, as if glued to the
            camera (dataset version 2's world, kept as a stress case).
        partner: render the partner across the table (who moves on their own).
        toys: number of toys on the table.
        noise, blur, exposure, compression: imaging effects (sensor noise, motion blur from
            head rotation, auto-exposure changes, JPEG artefacts).
        supersample: anti-aliasing: textures are drawn at this multiple of the protocol's
            resolution and area-averaged down to it (see ``render``); 1 draws them at it.
        vary: every sequence draws its own settings from a random stream of its own
            (``variation.draw``): horizontal field of view 50-120 degrees (and so its own
            ``Camera`` and exact flow), effect strengths (noise sigma 0.5-6 levels, JPEG base
            quality 25-95, exposure-gain amplitude 0-0.35, blur exposure fraction 0.1-0.9),
            toys 0-20, partner with probability 0.7, 0-3 hands of scale 0.6-1.6 and speed
            0.5-2 anchored to the body with probability 0.85 (else to the screen), surface
            styles (lab, textured, blank, tinted, mixed per surface, and posters cut from
            matplotlib's sample photos in about 40% of sequences) and
            head-motion statistics (gaze-shift peak speeds x0.4-1.5, fixations x0.5-2).
            The drawn values replace ``fov_deg``, ``toys``, ``partner``, ``hand_count``,
            ``hand_scale``, ``hand_speed`` and ``hand_anchor`` unless these are in ``pinned``; the switches
            ``hands``, ``partner=0``, ``translation`` and the four effects still turn things
            off, and ``seed``, the split sizes, ``fps`` and ``supersample`` apply as usual.
        pinned: with ``vary``, the fields of ``PINNABLE`` the user gave explicitly
            (``varied:fov_deg=90`` gives every sequence a 90 degree camera); sorted names.
        sequence_pairs: at most this many pairs per sequence (at the paper's protocol): the
            splits are cut into as many sequences as that needs, at least three and one.
            0 (the default; the ``varied`` preset's is 600, 20 s) keeps the paper's three
            train and one test sequence. More sequences mean more draws with ``vary``.
        cache: keep rendered frames in an on-disk memory-mapped cache (not part of the
            fingerprint: it does not change the pairs).
    """

    preset: str = DEFAULT_PRESET
    seed: int = 0
    train_pairs: int = 24950
    test_pairs: int = 8797
    fov_deg: float = 70.0
    fps: float = 30.0
    translation: bool = True
    hands: bool = True
    hand_count: int = 2
    hand_scale: float = 1.0
    hand_speed: float = 1.0
    hand_anchor: str = "body"
    partner: bool = True
    toys: int = 9
    noise: bool = True
    blur: bool = True
    exposure: bool = True
    compression: bool = True
    supersample: int = 2
    vary: bool = False
    pinned: tuple[str, ...] = ()
    sequence_pairs: int = 0
    cache: bool = False

    def to_dict(self) -> dict[str, Any]:
        """The options that determine the pairs (``cache`` left out; ``vary`` and ``pinned``
        only when ``vary`` is on, so the other presets keep their fingerprints)."""
        d = dataclasses.asdict(self)
        d.pop("cache")
        if not self.vary:
            d.pop("vary")
            d.pop("pinned")
        else:
            d["pinned"] = list(self.pinned)
        if not self.sequence_pairs:
            d.pop("sequence_pairs")
        return d


# name -> (kind, low, high, description). Ranges are inclusive.
_OPTIONS: dict[str, tuple[str, float, float, str]] = {
    "seed": ("int", 0, 2**63 - 1, "master random seed"),
    "train_pairs": ("int", 1, 10_000_000, "pairs in the train split at frame step 5, stride 1"),
    "test_pairs": ("int", 1, 10_000_000, "pairs in the test split at frame step 5, stride 1"),
    "fov_deg": ("float", 20.0, 120.0, "horizontal field of view in degrees"),
    "fps": ("float", 1.0, 1000.0, "frame rate in frames per second"),
    "translation": ("bool", 0, 1, "small head translation (parallax)"),
    "hands": ("bool", 0, 1, "render hands"),
    "hand_count": ("int", 0, 4, "most hands in view at once"),
    "hand_scale": ("float", 0.25, 3.0, "hand size multiplier"),
    "hand_speed": ("float", 0.1, 5.0, "hand speed multiplier"),
    "hand_anchor": ("choice", 0, 0, "body: the wearer's hands on a slowly turning torso, the partner's in the "
                                    "world; screen: every hand glued to the camera (the stress case)"),
    "partner": ("bool", 0, 1, "render the partner across the table"),
    "toys": ("int", 0, 40, "toys on the table"),
    "effects": ("bool", 0, 1, "all imaging effects at once (noise, blur, exposure, compression)"),
    "noise": ("bool", 0, 1, "sensor noise"),
    "blur": ("bool", 0, 1, "motion blur from head rotation"),
    "exposure": ("bool", 0, 1, "auto-exposure gain changes"),
    "compression": ("bool", 0, 1, "JPEG compression artefacts"),
    "supersample": ("int", 1, 4, "draw textures at this multiple of the protocol resolution, then area-average"),
    "vary": ("bool", 0, 1, "every sequence draws its own camera, effects, scene, textures and head motion "
                           "(the varied preset); explicit fov_deg, toys, partner, hand_count, hand_scale, "
                           "hand_speed, hand_anchor pin those"),
    "sequence_pairs": ("int", 0, 10_000_000, "most pairs per sequence; 0: the paper's 3 train + 1 test "
                                             "sequences (varied: 600)"),
    "cache": ("bool", 0, 1, "on-disk memory-mapped frame cache"),
}

_GRAMMAR = ("synthetic[:PRESET][:key=value...], e.g. synthetic:textured:hands=0:effects=0, "
            "synthetic:lab:hand_anchor=screen or synthetic:varied:seed=3:train_pairs=5000")


def option_help() -> str:
    """One line per option: name, valid range, meaning (for ``--help`` texts and errors)."""
    lines = []
    for name, (kind, lo, hi, text) in _OPTIONS.items():
        valid = _valid(kind, lo, hi, name, "|", "..")
        lines.append(f"{name}={valid}: {text}")
    return "\n".join(lines)


def parse_arg(arg: str | None) -> SyntheticConfig:
    """Parse ``PRESET[:key=value...]`` (``None`` or empty: the ``lab`` preset's defaults).

    Raises:
        HmbenchError: unknown preset or option, malformed ``key=value``, or a value out of
            its range; the message names the option and its valid values.
    """
    parts = [p.strip() for p in (arg or "").split(":")]
    parts = [p for p in parts if p]
    preset = DEFAULT_PRESET
    if parts and "=" not in parts[0]:
        preset = parts.pop(0)
        if preset not in PRESETS:
            raise HmbenchError(f"unknown synthetic preset {preset!r}; valid presets: {', '.join(PRESETS)}",
                               hint=f"{_did_you_mean(preset, PRESETS)}use {_GRAMMAR}")
    values: dict[str, Any] = {}
    for part in parts:
        if "=" not in part:
            raise HmbenchError(f"synthetic option {part!r} is not key=value (or the preset must come first)",
                               hint=f"use {_GRAMMAR}; presets: {', '.join(PRESETS)}")
        key, _, text = part.partition("=")
        key = key.strip()
        if key not in _OPTIONS:
            close = difflib.get_close_matches(key, list(_OPTIONS), n=1)
            if close:
                line = next(line for line in option_help().splitlines() if line.startswith(f"{close[0]}="))
                raise HmbenchError(f"unknown synthetic option {key!r}; did you mean {close[0]!r}?",
                                   hint=f"{line} (valid options: {', '.join(_OPTIONS)})")
            raise HmbenchError(f"unknown synthetic option {key!r}; valid options: {', '.join(_OPTIONS)}",
                               hint=option_help())
        values[key] = _parse_value(key, text.strip())
    effects = values.pop("effects", None)
    fields: dict[str, Any] = {"preset": preset, **PRESET_DEFAULTS[preset]}
    if effects is not None:
        fields.update({name: effects for name in EFFECTS})
    fields.update(values)
    if fields.get("vary"):
        fields["pinned"] = tuple(sorted(name for name in PINNABLE if name in values))
    return SyntheticConfig(**fields)


def _parse_value(key: str, text: str) -> Any:
    kind, lo, hi, description = _OPTIONS[key]
    valid = _valid(kind, lo, hi, key, " or ", " to ")
    if kind == "choice":
        if text not in _CHOICES[key]:
            raise HmbenchError(f"synthetic option {key}={text!r} is not valid: {key} must be {valid}",
                               hint=f"{_did_you_mean(text, _CHOICES[key])}{key}: {description}")
        return text
    try:
        if kind == "bool":
            if text not in ("0", "1"):
                raise ValueError(text)
            return text == "1"
        value = int(text) if kind == "int" else float(text)
    except ValueError:
        raise HmbenchError(f"synthetic option {key}={text!r} is not valid: {key} must be {valid}",
                           hint=f"{key}: {description}; e.g. {key}={_example(kind, lo, hi)}") from None
    if not (lo <= value <= hi):  # also rejects NaN
        raise HmbenchError(f"synthetic option {key}={text} is out of range: {key} must be {valid}",
                           hint=f"{key}: {description}")
    return value


def _did_you_mean(word: str, valid: Any) -> str:
    """``"did you mean 'x'? "`` for the closest of ``valid``, or nothing."""
    close = difflib.get_close_matches(word, list(valid), n=1)
    return f"did you mean {close[0]!r}? " if close else ""


def _example(kind: str, lo: float, hi: float) -> str:
    return "0" if kind == "bool" else _fmt(lo if lo > 0 else min(hi, 1))


_CHOICES = {"hand_anchor": HAND_ANCHORS}


def _valid(kind: str, lo: float, hi: float, key: str, either: str, through: str) -> str:
    if kind == "bool":
        return f"0{either}1"
    if kind == "choice":
        return either.join(_CHOICES[key])
    return f"{_fmt(lo)}{through}{_fmt(hi)}"


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"
