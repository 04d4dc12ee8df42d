"""The paper's four ways to train FlowNet⁺ for head speed (Sec. 3.2), one class each.

=====================  =============================  ==========================================
name                   starts from                    trains
=====================  =============================  ==========================================
``flownet-whole``      random weights                 everything
``flownet-last``       pretrained FlowNetS            only the added layers (``head.*``)
``flownet-finetune``   pretrained FlowNetS            everything, learning rate / 100
``flownet-only``       the trained ``flownet-last``   only FlowNetS (``flownet.*``), head frozen
=====================  =============================  ==========================================

Input: both frames (6 channels, layout ``first+second``), as value/255 - 0.5, resized to
the FlowNetS input side of the profile (``pretrain.SETTINGS``: cpu 128, tiny 64, paper
128). FlowNetS's width and normalisation follow the pretraining settings too (cpu 1/4 and
tiny 1/16 with batch normalisation, paper 1 without: the published network).
Training is the shared trainer (``training.train``: L2 on normalised speed, Adam, batches
of 32, bin-balanced epochs, best validation epoch), with its ``trainable`` predicate and
``learning_rate_factor``.

"Pretrained FlowNetS" is ``pretrain.pretrained_flownets`` (cached, shared by the three
estimators that need it), or the file given by the option ``flownet_weights``
(``--option NAME.flownet_weights=PATH``; layout in ``flownet``). The pretraining's seed is
the option ``pretrain_seed``, 0 whatever the training ``seed``: the training seeds of a
``--seeds`` run share one pretrained FlowNetS, as the paper's networks shared the published
one, and three seeds cost one pretraining. ``flownet-only`` needs a
trained ``flownet-last`` on the same kept train pairs: both look it up in
``<cache>/flownet-stage/<key>/model.pt`` (``flownet-last`` writes it after training;
``flownet-only`` trains it there first when it is missing).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import torch

from hmbench import cache
from hmbench.errors import HmbenchError
from hmbench.option_schema import EstimatorOption
from hmbench_estimators.cnn import checkpoint, inputs, pretrain, store
from hmbench_estimators.cnn.estimators import OPTIONS, VggEstimator
from hmbench_estimators.cnn.flownet import FlowNetPlus, load_flownets_state
from hmbench_estimators.cnn.profiles import DEFAULT_PROFILE
from hmbench_estimators.cnn.progress import TrainingProgress
from hmbench_estimators.paper_table1 import TABLE1

#: Which parameters train in each mode (None: all of them).
TRAINABLE: dict[str, Callable[[str], bool] | None] = {
    "all": None,
    "head": lambda name: name.startswith("head."),
    "flownet": lambda name: name.startswith("flownet."),
}
FINETUNE_LR_FACTOR = 0.01


class FlowNetEstimator(VggEstimator):
    """Base of the four: FlowNet⁺ on both frames; subclasses pick the start and what trains.

    Args:
        profile: ``paper``, ``cpu`` (default) or ``tiny``.
        weights: a FlowNet⁺ checkpoint to use instead of training.
        seed: seeds initialisation, the reservoir and the epochs.
        pretrain_seed: seeds hmbench's FlowNetS pretraining (0 for every ``seed``; ignored by
            ``flownet-whole`` and with ``flownet_weights``).
        flownet_weights: a FlowNetS state-dict file (``flownet`` module docstring) used
            instead of hmbench's own pretraining (ignored by ``flownet-whole``).
        speed_loss: as for the VGG estimators (``linear``, the paper's, or ``log``).
        input_camera: as for the VGG estimators (``native``, the paper's, or ``canonical``).
        natural_share: as for the VGG estimators (0, the paper's undersampler, to below 1).
    """

    version = "2"  # 2: FlowNetS-BN for the cpu and tiny profiles
    options = (*OPTIONS, EstimatorOption("flownet_weights", None, "a FlowNetS state-dict file instead of hmbench's "
                                         "own pretraining (--flownet-weights; flownet-whole ignores it)",
                                         type="path", nullable=True),
               EstimatorOption("pretrain_seed", 0, "seed of hmbench's FlowNetS pretraining, 0 for every --seed so "
                               "that the training seeds share one pretrained FlowNetS", type="int", low=0))
    layout = inputs.DOUBLE_VISUAL
    start: ClassVar[str] = "random"  # random | pretrained | last
    trains: ClassVar[str] = "all"  # a key of TRAINABLE
    learning_rate_factor: ClassVar[float] = 1.0
    model: FlowNetPlus | None  # what build_model makes

    def __init__(self, profile: str = DEFAULT_PROFILE, weights: str | Path | None = None, seed: int = 0,
                 flownet_weights: str | Path | None = None, speed_loss: str = "linear", input_camera: str = "native",
                 natural_share: float = 0.0, pretrain_seed: int = 0) -> None:
        # flownet-whole starts from random weights: a FlowNetS file means nothing to it (and keys nothing)
        self.flownet_weights = None if flownet_weights is None or self.start == "random" else Path(flownet_weights)
        self._flownet_sha256 = None
        if self.flownet_weights is not None:
            if not self.flownet_weights.is_file():  # its keys and shapes are checked when it is used
                raise HmbenchError(f"no FlowNetS weights file at {self.flownet_weights}",
                                   hint="give the path of a state-dict file (flownet_weights)")
            self._flownet_sha256 = checkpoint.file_sha256(self.flownet_weights)
        super().__init__(profile=profile, weights=weights, seed=seed, speed_loss=speed_loss, input_camera=input_camera,
                         natural_share=natural_share)
        if self.flownet_weights is not None:
            self.config["flownet_weights"] = str(self.flownet_weights)
        self.pretrain_seed = 0 if self.start == "random" else int(pretrain_seed)
        if self.pretrain_seed != 0:  # config holds what was given, not the defaults
            self.config["pretrain_seed"] = self.pretrain_seed
        self.pretrain_report: dict[str, Any] = {}

    @property
    def settings(self) -> pretrain.PretrainSettings:
        return pretrain.settings_for(self.profile)

    def describe(self) -> dict[str, Any]:
        info = super().describe()
        s = self.settings
        start = {"random": "random weights", "last": "the trained flownet-last"}.get(self.start, "pretrained FlowNetS")
        info["training"].update({"network": "FlowNet+ (FlowNetS + 3 conv + FC 128 + sigmoid)", "starts_from": start,
                                 "trains": self.trains, "learning_rate_factor": self.learning_rate_factor,
                                 "flownet_width": s.width, "flownet_batch_norm": s.batch_norm,
                                 "flownet_input_px": s.net_px})
        if self.start != "random":
            # Everything the pretrained weights depend on, so a fitted state or a cached first stage
            # never outlives the FlowNetS it was trained from (the pretraining's own cache key).
            # Up to version 2 the pretraining's seed was the training seed, unrecorded: it is named
            # where the two differ, so that every earlier key still means what it computed.
            pretraining = {**s.to_dict(), "version": pretrain.VERSION, "generator": pretrain.generator_version()}
            if self.pretrain_seed != self.seed:
                pretraining["seed"] = self.pretrain_seed
            info["training"]["flownets"] = ({"file_sha256": self._flownet_sha256} if self._flownet_sha256 else
                                            {"pretraining": pretraining})
        return info

    def build_model(self) -> FlowNetPlus:
        return FlowNetPlus(self.settings.width, self.settings.net_px, self.settings.batch_norm)

    def _meta(self) -> dict[str, Any]:
        meta = {"architecture": self.name, "layout": self.layout.name, "profile": self.profile.to_dict(),
                "speed_scale_deg_per_dt": self.scale_deg_per_dt, "image_mean": inputs.IMAGE_MEAN,
                "seed": self.seed, **self._camera_meta(), "training": self.training_summary}
        meta["network"] = {"base": "flownet-plus", "flownet_width": self.settings.width,
                           "flownet_batch_norm": self.settings.batch_norm,
                           "net_px": self.settings.net_px, "input_px": self.profile.input_px}
        if self.pretrain_report:
            meta["flownets_pretraining"] = {k: v for k, v in self.pretrain_report.items() if k != "history"}
        return meta

    # -- training ------------------------------------------------------------------------

    def _flownets_state(self, progress: TrainingProgress) -> dict[str, torch.Tensor]:
        if self.flownet_weights is not None:
            return load_flownets_state(self.flownet_weights, self.settings.width, self.settings.batch_norm)
        state, report = pretrain.pretrained_flownets(self.profile, self.pretrain_seed, log=progress.message)
        self.pretrain_report = report
        epe = report["epe_px"]
        progress.message(f"pretrained FlowNetS ({report['cache']}): held-out EPE {epe['pretrained']:.3f} px "
                         f"(untrained {epe['untrained']:.3f}, DIS {epe['dis']:.3f})")
        return state

    def _first_stage(self) -> FlowNetLast:
        """The ``flownet-last`` that ``flownet-only`` starts from: this estimator's profile, seed,
        FlowNetS weights and every training option (``training_options``)."""
        return FlowNetLast(self.profile.name, seed=self.seed, flownet_weights=self.flownet_weights,
                           pretrain_seed=self.pretrain_seed, **self.training_options())

    def _stage_dir(self, kept: store.PairStore) -> Path:
        last = self._first_stage()
        key = cache.cache_key({"estimator": last.describe(), "data": kept.digest(), "scale": self.scale_deg_per_dt})
        return cache.cache_dir() / "flownet-stage" / key

    def _fit_kept(self, kept: store.PairStore, device: torch.device,
                  progress: TrainingProgress) -> tuple[torch.nn.Module, dict[str, Any]]:
        torch.manual_seed(self.seed)
        model = self.build_model()
        summary: dict[str, Any] = {}
        if self.start == "pretrained":
            model.flownet.load_state_dict(self._flownets_state(progress))
        elif self.start == "last":
            state, summary["first_stage"] = self._trained_last(kept, device, progress)
            model.load_state_dict(state)
        result = self._train_model(model, kept, device, progress, trainable=TRAINABLE[self.trains],
                                   learning_rate_factor=self.learning_rate_factor)
        summary.update(result.to_dict())
        if self.name == FlowNetLast.name:
            self._save_stage(kept, model, summary)
        return model, summary

    def _save_stage(self, kept: store.PairStore, model: torch.nn.Module, summary: dict[str, Any]) -> None:
        directory = self._stage_dir(kept)
        if not directory.exists():
            meta = {"architecture": FlowNetLast.name, "layout": self.layout.name, "profile": self.profile.to_dict(),
                    **self._camera_meta(), "training": summary}
            cache.write_dir_atomically(directory, lambda tmp: checkpoint.save_checkpoint(
                tmp / "model.pt", model.state_dict(), meta))

    def _trained_last(self, kept: store.PairStore, device: torch.device,
                      progress: TrainingProgress) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Weights and summary of ``flownet-last`` trained on these kept pairs (cached)."""
        path = self._stage_dir(kept) / "model.pt"
        if path.is_file():
            try:
                state, meta = checkpoint.load_checkpoint(path, self._expected_meta(FlowNetLast.name))
                self.build_model().load_state_dict(state)
                progress.message(f"{self.name}: starting from the cached trained flownet-last ({path})")
                return state, {**meta.get("training", {}), "cache": "hit"}
            except Exception as exc:  # retrain it
                progress.message(f"ignoring unreadable flownet-last stage {path}: {exc}")
        progress.message(f"{self.name}: training flownet-last first")
        last = self._first_stage()
        last.device = self.device
        last.scale_deg_per_dt = self.scale_deg_per_dt
        model, summary = last._fit_kept(kept, device, progress)
        self.pretrain_report = last.pretrain_report
        return model.state_dict(), {**summary, "cache": "miss"}


class FlowNetWhole(FlowNetEstimator):
    """FlowNet⁺ from random weights, everything trained: the paper's "Whole"."""

    name = "flownet-whole"
    paper = TABLE1[name]
    start, trains = "random", "all"


class FlowNetLast(FlowNetEstimator):
    """Pretrained FlowNetS frozen, only the added layers trained: "Last layers"."""

    name = "flownet-last"
    paper = TABLE1[name]
    start, trains = "pretrained", "head"


class FlowNetFinetune(FlowNetEstimator):
    """Pretrained FlowNetS, everything trained with the learning rate / 100: "Fine-tune"."""

    name = "flownet-finetune"
    paper = TABLE1[name]
    start, trains = "pretrained", "all"
    learning_rate_factor = FINETUNE_LR_FACTOR


class FlowNetOnly(FlowNetEstimator):
    """The trained ``flownet-last``, then only FlowNetS trained, the head frozen: "FlowNet only"."""

    name = "flownet-only"
    paper = TABLE1[name]
    start, trains = "last", "flownet"
