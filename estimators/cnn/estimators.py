"""The paper's five VGG-based estimators (Sec. 3.1, Table 1), one class each.

==========================  =======================  ===========================================
name                        input                    network
==========================  =======================  ===========================================
``vgg-flow``                flow, 2 channels         base CNN
``vgg-flow-visual``         flow + first, 5          base CNN, early fusion
``vgg-flow-visual-late``    flow | first, 2 + 3      two base-CNN streams, late fusion (Fig. 3b)
``vgg-flow-double-visual``  flow + both frames, 8    base CNN, early fusion
``vgg-double-visual``       both frames, 6           base CNN, no flow
==========================  =======================  ===========================================

The network predicts speed in degrees per Δt divided by ``speed_scale_deg_per_dt`` (the
train split's 99.9th percentile speed, rounded up to a whole 5° bin, so that one glitch
in a recording's gyro cannot squash the range; faster pairs train towards 1; stored in
the checkpoint), and
the estimate in deg/s is that times the scale, divided by the pair's ``dt``. Degrees per
Δt rather than per second because flow measures motion per Δt.

Options beyond the paper, each keyed into ``describe()`` only when not its default (so
the paper's configuration keeps every existing cache entry): ``speed_loss``, ``input_camera``
(``canonical``: frames resampled to one canonical 70° camera before any input is made,
see ``canonical``; the estimator then needs the dataset's camera) and ``natural_share``
(``training.train``).
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from hmbench import cache
from hmbench.errors import HmbenchError
from hmbench.estimator import Estimator
from hmbench.option_schema import EstimatorOption
from hmbench.pair import Pair
from hmbench.reporter import Reporter
from hmbench_estimators.cnn import canonical, checkpoint, inputs, store, training
from hmbench_estimators.cnn.models import VggSpeedNet, fused_for_inference
from hmbench_estimators.cnn.profiles import DEFAULT_PROFILE, PROFILES, get_profile
from hmbench_estimators.cnn.progress import ReporterProgress, RichProgress, TrainingProgress
from hmbench_estimators.paper_table1 import TABLE1
from hmbench_estimators.reference_rates import ReferenceRates

CHECKPOINT_FILE = "model.pt"
#: The options of the five (and, with ``flownet_weights``, of the FlowNet+ four): the constructor's keywords.
OPTIONS: tuple[EstimatorOption, ...] = (
    EstimatorOption("profile", DEFAULT_PROFILE, "training profile (--profile): network width, epochs, pairs "
                    "per bin", type="str", choices=tuple(PROFILES)),
    EstimatorOption("weights", None, "a checkpoint to use instead of training (--weights)", type="path",
                    nullable=True),
    EstimatorOption("seed", 0, "seed of weight initialisation, the reservoir and the epoch schedule (--seed)",
                    type="int"),
    EstimatorOption("speed_loss", "linear", "training loss (--speed-loss): linear, the paper's, or log",
                    type="str", choices=tuple(training.SPEED_LOSSES)),
    EstimatorOption("input_camera", canonical.NATIVE, "input frames (--input-camera): native, the paper's, or "
                    "resampled to the canonical 70 degree camera", type="str", choices=canonical.CAMERA_MODES),
    EstimatorOption("natural_share", 0.0, "share of each epoch drawn at the train split's own speed "
                    "distribution (--natural-share; 0: the paper's)", type="float", low=0.0, high=1.0,
                    high_open=True),
)
_INFER_BATCH = 64


class VggEstimator(ReferenceRates, Estimator):
    """Base of the five: VGG-A-BN regressor on one input layout (subclasses pick it).

    Args:
        profile: training profile, ``paper``, ``cpu`` (default) or ``tiny``
            (``hmbench_estimators.cnn.profiles``).
        weights: a checkpoint file to use instead of training (``--weights``).
        seed: seeds weight initialisation, the reservoir and the epoch schedule.
        speed_loss: ``linear`` (default, the paper's L2 on the normalised speed) or ``log``
            (L2 on log(1 + speed): precise near still, where real head-camera footage mostly
            is; not the paper's, opt-in: ``--speed-loss log``); see ``training``.
        input_camera: ``native`` (default, the paper's: the whole frame resized) or ``canonical``
            (each pair's frames resampled to the canonical camera, ``canonical``, before
            training and inference: the estimator then needs the dataset's camera, and a
            pair without one is answered NaN).
        natural_share: in [0, 1); 0 (default) is the paper's bin-balanced undersampler, more
            draws that share of each epoch at the train stream's own bin frequencies (see
            ``training.train``).
    """

    version = "1"
    options = OPTIONS
    layout: ClassVar[inputs.Layout] = inputs.FLOW
    late_fusion: ClassVar[bool] = False

    def __init__(self, profile: str = DEFAULT_PROFILE, weights: str | Path | None = None, seed: int = 0,
                 speed_loss: str = "linear", input_camera: str = canonical.NATIVE, natural_share: float = 0.0) -> None:
        self.profile = get_profile(profile)
        training.speed_loss(speed_loss, 1.0)  # an unknown name fails here, before any training
        self.speed_loss = speed_loss
        self.input_camera = canonical.check_camera_mode(input_camera)
        # out of [0, 1) fails here, before any training
        self.natural_share = training.check_natural_share(natural_share)
        super().__init__(profile=self.profile.name, weights=None if weights is None else str(weights), seed=int(seed))
        # each only when not the default: the paper's configuration keys every existing cache entry as before
        if speed_loss != "linear":
            self.config["speed_loss"] = speed_loss
        if self.input_camera != canonical.NATIVE:
            self.config["input_camera"] = self.input_camera
            self.needs = frozenset(type(self).needs | {"camera"})  # type: ignore[misc]  # per instance: by option
        if self.natural_share != 0.0:
            self.config["natural_share"] = self.natural_share
        self.seed = int(seed)
        self.weights_path = None if weights is None else Path(weights)
        self.model: torch.nn.Module | None = None
        self.scale_deg_per_dt: float | None = None
        self.training_summary: dict[str, Any] = {}
        self._progress: TrainingProgress | None = None
        self._train_key: str | None = None
        self._fused: tuple[Any, torch.device, torch.nn.Module] | None = None
        self._weights_sha256: str | None = None
        if self.weights_path is not None:
            self._load(self.weights_path)
            self._weights_sha256 = checkpoint.file_sha256(self.weights_path)

    # -- what the runner asks ------------------------------------------------------------

    @property
    def trainable(self) -> bool:
        """False when ``weights`` were given: the checkpoint is used as it is."""
        return self.weights_path is None

    def training_options(self) -> dict[str, Any]:
        """The options that change what training does, as keyword arguments of the constructor:
        a second estimator built from them (FlowNet⁺'s first stage) trains the same way."""
        return {"speed_loss": self.speed_loss, "input_camera": self.input_camera, "natural_share": self.natural_share}

    def describe(self) -> dict[str, Any]:
        info = super().describe()
        info["training"] = {**self.profile.to_dict(), "loss": training.SPEED_LOSSES[self.speed_loss],
                            "optimizer": "Adam (default hyper-parameters)",
                            "undersampling": f"{self.profile.bin_deg:g} degree per Δt bins",
                            "layout": self.layout.name, "fusion": "late" if self.late_fusion else "early"}
        if self.natural_share != 0.0:  # recorded only when not the paper's, like config
            info["training"]["natural_share"] = self.natural_share
        if self.input_camera != canonical.NATIVE:
            info["training"]["input_camera"] = {**canonical.key_fields(self.input_camera),
                                                "size_px": self.profile.input_px}
        if self._weights_sha256:
            info["weights_sha256"] = self._weights_sha256
        return info

    def prepare_fit(self, reporter: Reporter, dataset_label: str, train_key: str | None = None) -> None:
        """Called by ``hmbench.engine.fitting`` before ``fit``: show progress through the run's reporter,
        and ``train_key`` names the train split, so its kept pairs can be shared (see ``store``)."""
        self._progress = ReporterProgress(reporter, self.name, dataset_label)
        self._train_key = train_key

    # -- the network ---------------------------------------------------------------------

    def build_model(self) -> torch.nn.Module:
        """A freshly initialised network for this estimator's layout and profile (a ``VggSpeedNet``;
        FlowNet⁺ for the FlowNet estimators)."""
        streams = self.layout.part_channels if self.late_fusion else (self.layout.channels,)
        return VggSpeedNet(streams, width=self.profile.width, input_px=self.profile.input_px)

    def _torch_device(self) -> torch.device:
        if self.device == "cuda" and not torch.cuda.is_available():
            raise HmbenchError("device cuda was asked for but torch sees no CUDA device",
                               hint="install a CUDA build of torch, or use --device cpu")
        return torch.device(self.device)

    def _meta(self) -> dict[str, Any]:
        model = self.model
        assert isinstance(model, VggSpeedNet)  # trained or loaded: build_model's network
        return {"architecture": self.name, "layout": self.layout.name, "profile": self.profile.to_dict(),
                "network": {"base": "vgg-a-bn", "streams": list(model.streams), "width": self.profile.width,
                            "input_px": model.input_px},
                "speed_scale_deg_per_dt": self.scale_deg_per_dt, "flow_method": inputs.FLOW_METHOD,
                "flow_scale_px": inputs.FLOW_SCALE_PX, "image_mean": inputs.IMAGE_MEAN, "seed": self.seed,
                **self._camera_meta(), "training": self.training_summary}

    def _camera_meta(self) -> dict[str, Any]:
        """What a checkpoint records, and loading checks, of the camera option."""
        return {"camera": self.input_camera, "canonical_fov_deg": canonical.CANONICAL_FOV_DEG}

    def _expected_meta(self, architecture: str | None = None) -> dict[str, Any]:
        """What ``checkpoint.load_checkpoint`` checks a checkpoint of this estimator against."""
        return {"architecture": architecture or self.name, "layout": self.layout.name,
                "profile": self.profile.to_dict(), **self._camera_meta()}

    # -- training ------------------------------------------------------------------------

    def fit(self, train_pairs: Iterable[Pair]) -> None:
        """Train on the stream of train pairs (see ``training`` and ``store``); resumable."""
        if self.weights_path is not None:
            return
        device = self._torch_device()
        progress = self._progress or RichProgress(self.name)
        if self._train_key is not None:
            kept = store.shared_store(train_pairs, self._train_key, self.profile, self.seed, camera=self.input_camera)
        else:
            kept = store.temporary_store(train_pairs, self.layout.parts, self.profile, self.seed,
                                         camera=self.input_camera)
        with kept:
            bin_deg = self.profile.bin_deg
            self.scale_deg_per_dt = max(bin_deg, math.ceil(kept.info["p999_deg_per_dt"] / bin_deg) * bin_deg)
            model, summary = self._fit_kept(kept, device, progress)
            stream = {"stream_pairs": kept.info["seen"], "stream_bin_counts": kept.info["bin_counts"]}
        self.model = model.eval()
        self.training_summary = {**summary, **stream, "device": str(device)}

    def _fit_kept(self, kept: store.PairStore, device: torch.device,
                  progress: TrainingProgress) -> tuple[torch.nn.Module, dict[str, Any]]:
        """Train a fresh network on the kept pairs; (trained model, training summary).

        Subclasses that start from other weights or freeze layers override this and call
        ``_train_model``.
        """
        torch.manual_seed(self.seed)
        model = self.build_model()
        result = self._train_model(model, kept, device, progress)
        return model, result.to_dict()

    def _train_model(self, model: torch.nn.Module, kept: store.PairStore, device: torch.device,
                     progress: TrainingProgress, **train_options: Any) -> training.TrainResult:
        """``training.train`` on the kept pairs, resumable under a key of this estimator and the
        data; ``train_options`` go to ``training.train`` (``trainable``, ``learning_rate_factor``).
        Trains ``model`` in place."""
        scale = self.scale_deg_per_dt
        assert scale is not None  # fit sets it from the kept pairs before any training
        data = training.TrainingData(deg_per_dt=kept.deg_per_dt, is_val=kept.is_val,
                                     inputs=lambda idx: inputs.to_tensor(kept.raw(idx, self.layout.parts),
                                                                         self.layout))
        key = cache.cache_key({"estimator": self.describe(), "data": kept.digest(),
                               "scale": self.scale_deg_per_dt})
        resume = cache.cache_dir() / "cnn-training" / self.name / key / "resume.pt"
        result = training.train(model, data, self.profile, scale, device=str(device),
                                seed=self.seed, progress=progress, resume_path=resume, loss=self.speed_loss,
                                natural_share=self.natural_share, stream_bin_counts=kept.info["bin_counts"],
                                **train_options)
        shutil.rmtree(resume.parent, ignore_errors=True)
        return result

    # -- inference -----------------------------------------------------------------------

    def estimate(self, pair: Pair) -> float:
        return float(self.estimate_batch([pair])[0])

    def estimate_batch(self, pairs: Sequence[Pair]) -> np.ndarray:
        """(B,) float64 deg/s for B pairs (frames (H, W, 3) uint8 RGB, any sizes, resized to the profile's input).

        With ``input_camera=canonical`` a pair without a camera is NaN.

        Raises:
            HmbenchError: the estimator is neither trained nor given weights.
        """
        if self.model is None or self.scale_deg_per_dt is None:
            raise HmbenchError(f"{self.name} has no trained weights",
                               hint="train it first (hmbench train), or pass --weights PATH")
        speed = np.full(len(pairs), np.nan, dtype=np.float64)
        usable = [i for i, p in enumerate(pairs) if self.input_camera == canonical.NATIVE or p.camera is not None]
        if not usable:
            return speed
        device = self._torch_device()
        net = self._inference_model(device)
        out = []
        with torch.inference_mode():
            for lo in range(0, len(usable), _INFER_BATCH):
                chunk = [pairs[i] for i in usable[lo:lo + _INFER_BATCH]]
                raw = inputs.raw_parts(chunk, self.layout, self.profile.input_px, camera=self.input_camera)
                out.append(net(inputs.to_tensor(raw, self.layout, device)).double().cpu().numpy())
        dt_s = np.array([pairs[i].dt for i in usable], dtype=np.float64)
        speed[usable] = np.concatenate(out) * self.scale_deg_per_dt / dt_s
        return speed

    def _inference_model(self, device: torch.device) -> torch.nn.Module:
        """``self.model`` with batch norm folded in, on ``device``; rebuilt when the model changes."""
        cached = self._fused
        if cached is None or cached[0] is not self.model or cached[1] != device:
            assert self.model is not None
            self._fused = cached = (self.model, device, fused_for_inference(self.model).to(device))
        return cached[2]

    # -- state ---------------------------------------------------------------------------

    def save_fitted(self, directory: Path) -> None:
        """Write ``model.pt`` (see ``checkpoint``) into ``directory``."""
        if self.model is None:
            raise HmbenchError(f"{self.name} has nothing to save: it is not trained")
        checkpoint.save_checkpoint(directory / CHECKPOINT_FILE, self.model.state_dict(), self._meta())

    def load_fitted(self, directory: Path) -> None:
        self._load(directory / CHECKPOINT_FILE)

    def _load(self, path: Path) -> None:
        state, meta = checkpoint.load_checkpoint(path, self._expected_meta())
        try:
            scale = float(meta["speed_scale_deg_per_dt"])
            if not (math.isfinite(scale) and scale > 0):
                raise ValueError(f"speed_scale_deg_per_dt is {scale}")
            model = self.build_model()
            model.load_state_dict(state)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise HmbenchError(f"checkpoint {path} does not fit {self.name} with profile {self.profile.name}: "
                               f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}",
                               hint="it was made by another version of the network; retrain with hmbench train",
                               ) from None
        self.model = model.eval()
        self.scale_deg_per_dt = scale
        self.training_summary = dict(meta.get("training") or {})


class VggFlow(VggEstimator):
    """VGG-A-BN on dense optical flow (2 channels): the paper's "Flow"."""

    name = "vgg-flow"
    paper = TABLE1[name]
    layout = inputs.FLOW


class VggFlowVisual(VggEstimator):
    """VGG-A-BN on flow + the first frame, early fusion (5 channels): "Flow+Visual"."""

    name = "vgg-flow-visual"
    paper = TABLE1[name]
    layout = inputs.FLOW_VISUAL


class VggFlowVisualLate(VggEstimator):
    """Flow and the first frame in two VGG-A-BN streams, fused before the FC layer: "Late Fusion"."""

    name = "vgg-flow-visual-late"
    paper = TABLE1[name]
    layout = inputs.FLOW_VISUAL
    late_fusion = True


class VggFlowDoubleVisual(VggEstimator):
    """VGG-A-BN on flow + both frames, early fusion (8 channels): "Flow+Double Visual"."""

    name = "vgg-flow-double-visual"
    paper = TABLE1[name]
    layout = inputs.FLOW_DOUBLE_VISUAL


class VggDoubleVisual(VggEstimator):
    """VGG-A-BN on both frames, no flow (6 channels): "Double Visual"."""

    name = "vgg-double-visual"
    paper = TABLE1[name]
    layout = inputs.DOUBLE_VISUAL
