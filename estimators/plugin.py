"""Registers hmbench's built-in estimators through the public ``hmbench`` entry-point group.

Targets are lazy ``"module:attr"`` strings so that ``hmbench list`` imports nothing heavy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import hmbench

if TYPE_CHECKING:
    import click

    from hmbench.hookspecs import Register, RegisterRunOption

#: The paper's learned estimators: (target, name, summary); they need nothing of a dataset.
LEARNED = (
    ("hmbench_estimators.cnn.estimators:VggFlow", "vgg-flow",
     "Paper Sec. 3.1: VGG-A-BN CNN on dense optical flow (learned; --profile, --weights)"),
    ("hmbench_estimators.cnn.estimators:VggFlowVisual", "vgg-flow-visual",
     "Paper Sec. 3.1: VGG-A-BN CNN on flow + first frame, early fusion (learned)"),
    ("hmbench_estimators.cnn.estimators:VggFlowVisualLate", "vgg-flow-visual-late",
     "Paper Sec. 3.1: flow and first frame in two VGG-A-BN streams, late fusion (learned)"),
    ("hmbench_estimators.cnn.estimators:VggFlowDoubleVisual", "vgg-flow-double-visual",
     "Paper Sec. 3.1: VGG-A-BN CNN on flow + both frames, early fusion (learned)"),
    ("hmbench_estimators.cnn.estimators:VggDoubleVisual", "vgg-double-visual",
     "Paper Sec. 3.1: VGG-A-BN CNN on both frames, no flow (learned)"),
    ("hmbench_estimators.cnn.flownet_estimators:FlowNetWhole", "flownet-whole",
     "Paper Sec. 3.2: FlowNet+ on both frames from random weights, all trained (learned)"),
    ("hmbench_estimators.cnn.flownet_estimators:FlowNetLast", "flownet-last",
     "Paper Sec. 3.2: pretrained FlowNetS frozen, only the added layers trained (learned)"),
    ("hmbench_estimators.cnn.flownet_estimators:FlowNetFinetune", "flownet-finetune",
     "Paper Sec. 3.2: pretrained FlowNet+ all fine-tuned, learning rate / 100 (learned)"),
    ("hmbench_estimators.cnn.flownet_estimators:FlowNetOnly", "flownet-only",
     "Paper Sec. 3.2: trained flownet-last, then only FlowNetS trained, head frozen (learned)"),
)


@hmbench.hookimpl
def register_estimators(register: Register) -> None:
    register("hmbench_estimators.zero:ZeroEstimator", name="zero",
             needs=set(), summary="Always 0 deg/s: the trivial estimator the paper's metric exposes")
    register("hmbench_estimators.linreg:LinearRegressionEstimator", name="linreg", aliases=("linear-regression",),
             needs=set(), summary="Paper baseline: line fitted to the mode of optical-flow magnitudes")
    register("hmbench_estimators.homography:HomographyEstimator", name="homography",
             aliases=("camera-geometry",), needs={"camera"},
             summary="Paper baseline: ORB + RANSAC homography, rotation K^-1 H K projected onto SO(3)")
    register("hmbench_estimators.kornia_rotation:KorniaRotationEstimator", name="kornia-rotation",
             needs={"camera"},
             summary="Robust rotation fit to DIS flow (RANSAC + Tukey IRLS on SO(3), torch/kornia); "
                     "gives direction too")
    register("hmbench_estimators.kornia_rotation_clip:KorniaRotationClipEstimator", name="kornia-rotation-clip",
             needs={"camera", "clip"},
             summary="Clip track: kornia-rotation between consecutive frames, rotations composed over the clip")
    for target, name, summary in LEARNED:
        register(target, name=name, needs=set(), summary=summary)


@hmbench.hookimpl
def register_run_options(register: RegisterRunOption) -> None:
    register("--flownet-weights", "flownet_weights", metavar="PATH", path=True, training=True,
             help="FlowNetS weights (a state dict, see hmbench_estimators.cnn.flownet) for the flownet-* "
                  "estimators instead of hmbench's own pretraining")
    # The three departures from the paper that make the learned estimators transfer to real
    # footage (docs/sim-to-real.md, docs/estimators/cnn.md); each defaults to the paper.
    register("--speed-loss", "speed_loss", metavar="linear|log", training=True,
             help="training loss of the learned estimators: linear (the paper's) or log (precise near still)")
    register("--natural-share", "natural_share", metavar="SHARE", training=True,
             help="share in [0, 1) of each training epoch drawn at the train split's own speed distribution "
                  "(0, the paper's: evenly per 5° bin)")
    register("--input-camera", "input_camera", metavar="native|canonical",
             help="learned estimators' input: native frames (the paper's) or resampled to one canonical "
                  "70° camera with the pair's intrinsics (needs the camera)")


@hmbench.hookimpl
def register_commands(cli: click.Group) -> None:
    from hmbench_estimators.cnn.cli import figure, pretrain

    cli.add_command(pretrain)
    cli.add_command(figure)
