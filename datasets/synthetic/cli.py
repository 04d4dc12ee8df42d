"""``hmbench export`` and ``hmbench inspect``: the synthetic dataset on disk and in pictures."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from hmbench.protocol import from_command_line

SPLITS = click.Choice(["train", "test"])


def _open(spec: str):
    """The synthetic dataset named by ``synthetic[:ARG]`` on the command line."""
    from hmbench.errors import HmbenchError
    from hmbench_datasets.synthetic.dataset import SyntheticDataset

    name, sep, arg = spec.partition(":")
    if name != "synthetic":
        raise HmbenchError(f"cannot export or inspect dataset {name!r}: only the synthetic dataset has ground-truth "
                           "flow to write", hint="use synthetic or synthetic:PRESET[:key=value...]")
    return SyntheticDataset(arg if sep else None)


_common = [
    click.argument("dataset", default="synthetic"),
    click.option("--split", type=SPLITS, default="test", show_default=True, help="which split's pairs"),
    click.option("--frame-step", type=click.IntRange(min=1), default=5, show_default=True, help="Δt in frames"),
    click.option("--resolution", default="128x128", show_default=True, help="WIDTHxHEIGHT"),
]


_Command = TypeVar("_Command", bound=Callable[..., Any])


def _with_common(fn: _Command) -> _Command:
    """``fn`` with the options every command here takes (``_common``)."""
    for decorator in reversed(_common):
        fn = decorator(fn)
    return fn


@click.command("export")
@_with_common
@click.option("--limit", type=click.IntRange(min=1), default=None, help="at most N pairs")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="folder for the recording (frames, recording.json, camera, flow, truth)")
def export(dataset: str, split: str, frame_step: int, resolution: str, limit: int | None, out_dir: Path) -> None:
    """Write synthetic pairs in the recording format (frames, orientation, camera, flow, truth).

    DATASET is synthetic[:PRESET[:key=value...]]; the result reads back with
    --datasets recording:OUT.

    \b
    Example:
      hmbench export synthetic:textured --split test --limit 200 --out /tmp/textured
    """
    from hmbench_datasets.synthetic.export import export_recording

    path = export_recording(_open(dataset), split, out_dir, from_command_line(frame_step, resolution), limit=limit)
    click.echo(str(path))


@click.command("inspect")
@_with_common
@click.option("--pairs", "n_pairs", type=click.IntRange(min=1, max=12), default=6, show_default=True,
              help="pairs in the montage")
@click.option("--limit", type=click.IntRange(min=1), default=None, help="histogram of the first N pairs only")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="folder for the montage and histogram PNGs")
def inspect(dataset: str, split: str, frame_step: int, resolution: str, n_pairs: int, limit: int | None,
            out_dir: Path) -> None:
    """Write a montage of sample pairs (frames, flow, hand masks) and the speed histogram (Fig. 2a).

    \b
    Example:
      hmbench inspect synthetic:lab --pairs 6 --out /tmp/lab-pictures
    """
    from hmbench_datasets.synthetic.inspect import write_montage, write_speed_histogram

    ds, protocol = _open(dataset), from_command_line(frame_step, resolution)
    out_dir.mkdir(parents=True, exist_ok=True)
    montage, histogram = out_dir / "montage.png", out_dir / "histogram.png"
    write_montage(ds, split, montage, protocol, n_pairs=n_pairs)
    write_speed_histogram(ds, split, histogram, protocol, limit=limit)
    click.echo(f"{montage}\n{histogram}")
