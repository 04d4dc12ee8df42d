"""Registers hmbench's built-in estimators through the public ``hmbench`` entry-point group.

Targets are lazy ``"module:attr"`` strings so that ``hmbench list`` imports nothing heavy.
"""

import hmbench


@hmbench.hookimpl
def register_estimators(register):
    register("hmbench_estimators.zero:ZeroEstimator", name="zero",
             needs=set(), summary="Always 0 deg/s: the trivial estimator the paper's metric exposes")
    register("hmbench_estimators.linreg:LinearRegressionEstimator", name="linreg", aliases=("linear-regression",),
             needs=set(), summary="Paper baseline: line fitted to the mode of optical-flow magnitudes")
    register("hmbench_estimators.homography:HomographyEstimator", name="homography",
             aliases=("camera-geometry",), needs={"camera"},
             summary="Paper baseline: ORB + RANSAC homography, rotation K^-1 H K projected onto SO(3)")
    register("hmbench_estimators.kornia_rotation:KorniaRotationEstimator", name="kornia-rotation",
             needs={"camera"},
             summary="Robust rotation fit to DIS flow (RANSAC + Tukey IRLS on SO(3), torch/kornia); gives direction too")
    register("hmbench_estimators.cnn.estimators:VggFlow", name="vgg-flow", needs=set(),
             summary="Paper Sec. 3.1: VGG-A-BN CNN on dense optical flow (learned; --profile, --weights)")
    register("hmbench_estimators.cnn.estimators:VggFlowVisual", name="vgg-flow-visual", needs=set(),
             summary="Paper Sec. 3.1: VGG-A-BN CNN on flow + first frame, early fusion (learned)")
    register("hmbench_estimators.cnn.estimators:VggFlowVisualLate", name="vgg-flow-visual-late", needs=set(),
             summary="Paper Sec. 3.1: flow and first frame in two VGG-A-BN streams, late fusion (learned)")
    register("hmbench_estimators.cnn.estimators:VggFlowDoubleVisual", name="vgg-flow-double-visual", needs=set(),
             summary="Paper Sec. 3.1: VGG-A-BN CNN on flow + both frames, early fusion (learned)")
    register("hmbench_estimators.cnn.estimators:VggDoubleVisual", name="vgg-double-visual", needs=set(),
             summary="Paper Sec. 3.1: VGG-A-BN CNN on both frames, no flow (learned)")
    register("hmbench_estimators.cnn.flownet_estimators:FlowNetWhole", name="flownet-whole", needs=set(),
             summary="Paper Sec. 3.2: FlowNet+ on both frames from random weights, all trained (learned)")
    register("hmbench_estimators.cnn.flownet_estimators:FlowNetLast", name="flownet-last", needs=set(),
             summary="Paper Sec. 3.2: pretrained FlowNetS frozen, only the added layers trained (learned)")
    register("hmbench_estimators.cnn.flownet_estimators:FlowNetFinetune", name="flownet-finetune", needs=set(),
             summary="Paper Sec. 3.2: pretrained FlowNet+ all fine-tuned, learning rate / 100 (learned)")
    register("hmbench_estimators.cnn.flownet_estimators:FlowNetOnly", name="flownet-only", needs=set(),
             summary="Paper Sec. 3.2: trained flownet-last, then only FlowNetS trained, head frozen (learned)")


@hmbench.hookimpl
def register_commands(cli):
    from hmbench_estimators.cnn.cli import figure, pretrain

    cli.add_command(pretrain)
    cli.add_command(figure)
