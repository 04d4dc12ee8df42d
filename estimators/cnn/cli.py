"""``hmbench pretrain flownet`` (FlowNetS on synthetic exact flow, with its EPE) and
``hmbench figure flow-difference`` (the paper's Figure 4c)."""

from __future__ import annotations

import json
from pathlib import Path

import click


@click.group()
def pretrain() -> None:
    """Pretrain networks that learned estimators start from (cached; shared by them).

    \b
    Example:
      hmbench pretrain flownet --profile cpu
    """


@pretrain.command("flownet")
@click.option("--profile", default="cpu", show_default=True, metavar="NAME", help="paper (GPU), cpu or tiny")
@click.option("--seed", type=int, default=0, show_default=True, help="seed of the estimators that will use it")
@click.option("--force", is_flag=True, help="pretrain again even when the cache has it")
@click.option("--json", "as_json", is_flag=True, help="print the report as JSON")
def pretrain_flownet(profile: str, seed: int, force: bool, as_json: bool) -> None:
    """Pretrain FlowNetS on the synthetic generator's exact flow; print held-out endpoint errors.

    flownet-last, flownet-finetune and flownet-only with the same --profile and --seed then
    start from these weights (see hmbench_estimators.cnn.pretrain).

    \b
    Example:
      hmbench pretrain flownet --profile cpu --seed 0
    """
    from rich.console import Console
    from rich.table import Table

    from hmbench_estimators.cnn import pretrain as pretraining
    from hmbench_estimators.cnn.profiles import get_profile

    err = Console(stderr=True)
    _, report = pretraining.pretrained_flownets(get_profile(profile), seed, force=force,
                                                log=lambda text: err.print(text, highlight=False))
    if as_json:
        click.echo(json.dumps({k: v for k, v in report.items()}, indent=2))
        return
    by_speed = report["epe_px_by_speed"]
    fast_px = report["fast_px"]
    table = Table(title=f"FlowNetS pretraining ({profile}, seed {seed}, cache {report['cache']}): "
                        f"EPE on {report['held_out_pairs']} held-out synthetic pairs")
    for col in ("flow", "EPE px, all", f"slow (< {fast_px:g} px)", f"fast ({report['held_out_fast_pairs']} pairs)"):
        table.add_column(col)
    for label, key in (("untrained FlowNetS", "untrained"), ("pretrained FlowNetS", "pretrained"),
                       ("OpenCV DIS (medium)", "dis"), ("zero flow", "zero_flow")):
        table.add_row(label, *("-" if by_speed[key][part] is None else f"{by_speed[key][part]:.3f}"
                               for part in ("all", "slow", "fast")))
    Console().print(table)
    err.print(f"weights: {report['path']}", highlight=False)


@click.group()
def figure() -> None:
    """Figures that need trained estimators.

    \b
    Example:
      hmbench figure flow-difference --limit 2000 --out figures/flow-difference.png
    """


@figure.command("flow-difference")
@click.option("--datasets", "-d", "dataset_spec", default="synthetic", show_default=True, help="NAME[:ARG]")
@click.option("--profile", default="cpu", show_default=True, metavar="NAME",
              help="the training profile the two estimators were trained with")
@click.option("--seed", type=int, default=0, show_default=True, help="the seed they were trained with")
@click.option("--limit", type=click.IntRange(min=1), default=None, help="at most N test pairs")
@click.option("--train-limit", type=click.IntRange(min=1), default=None,
              help="the --limit the two estimators were trained with (keys their cached state)")
@click.option("--frame-step", type=click.IntRange(min=1), default=5, show_default=True,
              help="Δt in frames, as trained")
@click.option("--resolution", default="128x128", show_default=True, help="WIDTHxHEIGHT, as trained")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
              default=Path("figures/flow-difference.png"), show_default=True, help="the PNG to write")
def flow_difference_cmd(dataset_spec: str, profile: str, seed: int, limit: int | None, train_limit: int | None,
                        frame_step: int, resolution: str, out_path: Path) -> None:
    """Heatmap of the mean |flow| of flownet-only minus flownet-last over the test split (Fig. 4c).

    Uses the two estimators' cached fitted state (hmbench train flownet-last,flownet-only
    with the same options first).

    \b
    Example:
      hmbench figure flow-difference --limit 2000 --out figures/flow-difference.png
    """
    from hmbench import cache, plugins
    from hmbench.engine import fitting, plan
    from hmbench.errors import HmbenchError
    from hmbench.protocol import from_command_line
    from hmbench_estimators.cnn import flow_difference as fd
    from hmbench_estimators.cnn.flownet_estimators import FlowNetEstimator, FlowNetLast, FlowNetOnly

    protocol = from_command_line(frame_step, resolution)
    (name, arg), = plan.parse_dataset_specs(dataset_spec)
    dataset = plugins.dataset_registry().get(name).load()(arg)
    trained: list[FlowNetEstimator] = []
    for cls in (FlowNetOnly, FlowNetLast):
        est = cls(profile=profile, seed=seed)
        directory = cache.fitted_dir(est.name, fitting.fit_key(est, dataset, protocol, train_limit))
        if not directory.is_dir():
            raise HmbenchError(f"{est.name} is not trained for {dataset.label} (profile {profile}, seed {seed})",
                               hint=f"run: hmbench train flownet-last,flownet-only --datasets {dataset_spec} "
                                    f"--profile {profile} --seed {seed}")
        est.load_fitted(directory)
        trained.append(est)
    only, last = trained[0].model, trained[1].model
    assert only is not None and last is not None  # load_fitted set them, or raised
    result = fd.flow_difference(only, last, dataset.pairs("test", protocol, limit), trained[0].profile.input_px)
    share, hands = result["suppressed_on_hands"], result["hand_area_share"]
    caption = (f"{dataset.label}, {result['pairs']} test pairs" +
               (f"; suppressed on hands {share:.0%} (hand area {hands:.0%})" if share is not None else ""))
    fd.write_heatmap(result["heatmap_px"], out_path, caption)
    click.echo(f"{out_path}: {caption}")
