"""Checkpoints: round trip, user weights, refusal of mismatched or code-carrying files."""

import os
import pickle

import numpy as np
import pytest
import torch

from hmbench.errors import HmbenchError
from hmbench_estimators.cnn import checkpoint, estimators
from tests.test_cnn_training import shift_pairs

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny-profile vgg-flow, its checkpoint directory and a few pairs."""
    pairs = shift_pairs(60, seed=3)
    est = estimators.VggFlow(profile="tiny")
    est.fit(iter(pairs))
    directory = tmp_path_factory.mktemp("fitted")
    est.save_fitted(directory)
    return est, directory, pairs[:6]


def test_round_trip_gives_the_same_predictions(trained):
    est, directory, pairs = trained
    again = estimators.VggFlow(profile="tiny")
    again.load_fitted(directory)
    assert np.allclose(again.estimate_batch(pairs), est.estimate_batch(pairs))
    assert again.scale_deg_per_dt == est.scale_deg_per_dt
    _, meta = checkpoint.load_checkpoint(directory / "model.pt", {"architecture": "vgg-flow", "layout": "flow",
                                                                 "profile": {"name": "tiny"}})
    assert meta["network"]["streams"] == [2] and meta["profile"]["name"] == "tiny"
    assert meta["speed_scale_deg_per_dt"] > 0 and "hmbench_version" in meta


def test_user_weights_replace_training(trained):
    est, directory, pairs = trained
    given = estimators.VggFlow(profile="tiny", weights=directory / "model.pt")
    assert not given.trainable
    assert np.allclose(given.estimate_batch(pairs), est.estimate_batch(pairs))
    assert len(given.describe()["weights_sha256"]) == 64


def test_checkpoint_for_another_architecture_is_refused(trained):
    _, directory, _ = trained
    with pytest.raises(HmbenchError, match="architecture 'vgg-flow', not 'vgg-flow-visual'"):
        estimators.VggFlowVisual(profile="tiny", weights=directory / "model.pt")


def test_checkpoint_for_another_profile_is_refused_with_a_hint(trained):
    _, directory, _ = trained
    with pytest.raises(HmbenchError, match="profile 'tiny', not 'cpu'") as info:
        estimators.VggFlow(profile="cpu", weights=directory / "model.pt")
    assert "--profile tiny" in info.value.hint


def test_checkpoint_for_another_layout_is_refused(trained, tmp_path):
    est, _, _ = trained
    meta = {**est._meta(), "layout": "flow+first"}
    checkpoint.save_checkpoint(tmp_path / "x.pt", est.model.state_dict(), meta)
    with pytest.raises(HmbenchError, match="layout 'flow\\+first', not 'flow'"):
        estimators.VggFlow(profile="tiny", weights=tmp_path / "x.pt")


def test_checkpoint_with_wrong_shapes_is_refused(trained, tmp_path):
    est, _, _ = trained
    state = {k: v[..., :1] if v.ndim == 4 else v for k, v in est.model.state_dict().items()}
    checkpoint.save_checkpoint(tmp_path / "x.pt", state, est._meta())
    with pytest.raises(HmbenchError, match="does not fit vgg-flow"):
        estimators.VggFlow(profile="tiny", weights=tmp_path / "x.pt")


class _Payload:
    """Unpickling this would create the marker file (i.e. run code)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.makedirs, (self.marker,))


@pytest.mark.parametrize("writer", ["torch", "pickle"])
def test_code_carrying_checkpoint_is_refused_and_never_run(trained, tmp_path, writer):
    est, _, _ = trained
    marker = tmp_path / "payload-ran"
    blob = {"format": checkpoint.FORMAT, "meta": est._meta(), "state_dict": {"w": _Payload(str(marker))}}
    path = tmp_path / "evil.pt"
    if writer == "torch":
        torch.save(blob, path)
    else:
        path.write_bytes(pickle.dumps(blob, protocol=2))  # what torch.load reads; it refuses newer framing too
    with pytest.raises(HmbenchError, match="could run code"):
        estimators.VggFlow(profile="tiny", weights=path)
    assert not marker.exists()


def test_damaged_or_foreign_files_are_refused(tmp_path):
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(HmbenchError, match="cannot read checkpoint"):
        estimators.VggFlow(profile="tiny", weights=tmp_path / "junk.pt")
    torch.save({"conv.weight": torch.zeros(1)}, tmp_path / "plain.pt")  # a bare state dict
    with pytest.raises(HmbenchError, match="not an hmbench checkpoint"):
        estimators.VggFlow(profile="tiny", weights=tmp_path / "plain.pt")
    with pytest.raises(HmbenchError, match="no checkpoint file"):
        estimators.VggFlow(profile="tiny", weights=tmp_path / "missing.pt")


def test_untrained_estimator_says_how_to_train():
    with pytest.raises(HmbenchError, match="no trained weights") as info:
        estimators.VggFlow(profile="tiny").estimate_batch(shift_pairs(1))
    assert "hmbench train" in info.value.hint


def test_unknown_profile_is_a_user_error():
    with pytest.raises(HmbenchError, match="unknown training profile 'huge'"):
        estimators.VggFlow(profile="huge")
