"""Checkpoints of learned estimators: weights plus what they are weights *of*.

A checkpoint is a ``torch.save`` file holding one dict of plain data:

- ``format``: ``"hmbench-checkpoint/1"``;
- ``meta``: ``architecture`` (the estimator's name, e.g. ``vgg-flow``), ``layout`` (input
  layout, e.g. ``flow+first``), ``profile`` (the training profile's dict), ``network``
  (streams, width, input size), ``speed_scale_deg_per_dt`` (the speed that output 1 stands
  for), the input normalisation, ``camera`` (the estimator's camera mode, ``native`` or
  ``canonical``; absent in checkpoints made before the option: ``native``) and
  ``canonical_fov_deg``, ``hmbench_version``, ``torch_version`` and a training summary;
- ``state_dict``: the network's tensors.

It is read with ``torch.load(weights_only=True)``, which unpickles only tensors and plain
containers: a file that would run code when loaded is refused, never executed. A checkpoint
made for another architecture, input layout, profile or camera mode is refused with a clear
error.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

import hmbench
from hmbench.errors import HmbenchError

FORMAT = "hmbench-checkpoint/1"
#: The metadata a checkpoint must match to be used, in the order they are checked.
CHECKED = ("architecture", "layout", "profile")
#: The camera mode of checkpoints that do not record one (made before the option existed).
DEFAULT_CAMERA = "native"


def save_checkpoint(path: Path, state_dict: Mapping[str, torch.Tensor], meta: Mapping[str, Any]) -> None:
    """Write weights and JSON-able metadata to ``path`` (atomically: a temporary file, then a rename)."""
    plain = json.loads(json.dumps({**meta, "hmbench_version": str(hmbench.__version__),
                                   "torch_version": str(torch.__version__)}))  # only JSON types: loadable safely
    blob = {"format": FORMAT, "meta": plain, "state_dict": {k: v.detach().cpu() for k, v in state_dict.items()}}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes (recorded for user-supplied weights)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_checkpoint(path: Path, expected: Mapping[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Read a checkpoint and check it was made for ``expected`` (keys of ``CHECKED``, and
    ``camera`` with ``canonical_fov_deg`` when ``expected`` has them).

    ``profile`` is compared by name (``expected["profile"]["name"]``).

    Returns:
        ``(state_dict, meta)``.

    Raises:
        HmbenchError: missing or unreadable file, a file that would run code, not an
            hmbench checkpoint, or one for another architecture, layout, profile or camera mode.
    """
    path = Path(path)
    if not path.is_file():
        raise HmbenchError(f"no checkpoint file at {path}", hint="check the path given to --weights")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "GLOBAL" not in str(exc):  # no callable asked for: damaged, or not a pickle at all
            raise HmbenchError(f"cannot read checkpoint {path}: {_reason(exc)}",
                               hint="the file is damaged or not a torch checkpoint") from None
        raise HmbenchError(
            f"refusing checkpoint {path}: it holds objects other than tensors and plain data, and loading it "
            f"could run code ({_reason(exc)})",
            hint="only use checkpoints written by hmbench (hmbench train), or convert the weights to a plain "
                 "state dict") from None
    except Exception as exc:  # truncated, not a torch file, ...
        raise HmbenchError(f"cannot read checkpoint {path}: {type(exc).__name__}: {exc}",
                           hint="the file is damaged or not a torch checkpoint") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT or not isinstance(blob.get("meta"), dict) \
            or not isinstance(blob.get("state_dict"), dict):
        raise HmbenchError(f"{path} is not an hmbench checkpoint (expected format {FORMAT!r})",
                           hint="use a checkpoint written by hmbench; see hmbench_estimators.cnn.checkpoint")
    meta = blob["meta"]
    for key in CHECKED:
        want = expected[key]["name"] if key == "profile" else expected[key]
        have = meta.get(key, {}).get("name") if key == "profile" and isinstance(meta.get(key), dict) else meta.get(key)
        if have != want:
            hint = {"architecture": f"use it with the estimator {have!r}, or a checkpoint made for {want!r}",
                    "layout": f"this checkpoint expects input layout {have!r}",
                    "profile": f"pass --profile {have}" if isinstance(have, str) else "retrain with hmbench train"}[key]
            raise HmbenchError(f"checkpoint {path} was made for {key} {have!r}, not {want!r}", hint=hint)
    if "camera" in expected:
        _check_camera(path, meta, expected)
    state = blob["state_dict"]
    if not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        raise HmbenchError(f"{path} has a malformed state dict", hint="the file is damaged")
    return state, meta


def _check_camera(path: Path, meta: Mapping[str, Any], expected: Mapping[str, Any]) -> None:
    """Refuse a checkpoint whose inputs were made with another camera mode (or canonical FOV)."""
    want, have = expected["camera"], meta.get("camera", DEFAULT_CAMERA)
    arch = meta.get("architecture", "NAME")
    if have != want:
        raise HmbenchError(f"checkpoint {path} was trained with input_camera={have!r}, not input_camera={want!r}: "
                           f"its network reads other inputs",
                           hint=f"load it with --option {arch}.input_camera={have} (or --input-camera {have}), "
                                f"or retrain with input_camera={want} (hmbench train)")
    want_fov = expected.get("canonical_fov_deg")
    have_fov = meta.get("canonical_fov_deg")
    if want != DEFAULT_CAMERA and want_fov is not None and have_fov != want_fov:
        raise HmbenchError(f"checkpoint {path} was trained on a canonical camera of {have_fov} degrees, not "
                           f"{want_fov}", hint=f"retrain {arch} with this hmbench (hmbench train)")


def _reason(exc: Exception) -> str:
    """The line of torch's weights-only error that names the refused object."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip().startswith(("Unsupported", "Trying to load"))]
    text = lines[0] if lines else str(exc).splitlines()[0]
    return text.split(" was not an allowed global")[0][:160]
