"""The Python API: ``hmbench.predict`` and ``hmbench.run``, for notebooks and scripts.

Each takes the keyword arguments its command takes, named as the command's parameters
(``frame_step=5``, ``hfov=118``, ``executor="process"``, ``out_dir=...``), and runs the
command's own body, so the options are parsed, checked and defaulted exactly as on the
command line (click's own conversion of each parameter, without a command line).
Imported lazily by ``hmbench.__getattr__``: ``import hmbench`` stays light.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

from hmbench.errors import HmbenchError, RunFailed

PathLike = str | os.PathLike


def predict(path: PathLike | Sequence[PathLike], estimator: str, **options: Any) -> Any:
    """Head speed of every pair of ``path`` (one or several sources) by ``estimator``.

    Args:
        path: what ``hmbench predict PATH`` reads: a video file, a folder of frames, a
            recording directory, a GoPro MP4, or ``"NAME:ARG"``.
        estimator: a registered estimator's name (``"kornia-rotation"``).
        **options: ``hmbench predict``'s options by parameter name, e.g. ``hfov=118``,
            ``camera="camera.json"``, ``fps=30``, ``frame_step=5``, ``stride=1``,
            ``resolution="128x128"``, ``weights=...``, ``train_on="synthetic"``,
            ``executor="process"``, ``workers=2``, ``limit=100``, ``out="speeds.csv"``,
            ``plot="speeds.png"``.

    Returns:
        A pandas DataFrame with the CSV's columns, one row per pair.

    Raises:
        HmbenchError: as the command (an unknown option names the valid ones).
    """
    from hmbench.cli import predict as cli_predict

    paths = [path] if isinstance(path, (str, os.PathLike)) else list(path)
    _, params = _command_params(cli_predict.predict, {"paths": [str(p) for p in paths], "estimator": estimator,
                                                      **options})
    return cli_predict.predict_rows(params, keep=True)


def run(estimators: str | Sequence[str] | None = None, datasets: str | Sequence[str] | None = None,
        **options: Any) -> Any:
    """``hmbench run`` from Python; returns the run as ``hmbench.results.load`` reads it.

    Args:
        estimators, datasets: names (a comma-separated string or a list); None: the
            command's defaults (all estimators, on the default dataset).
        **options: ``hmbench run``'s options by parameter name, e.g. ``limit=200``,
            ``out_dir="results/demo"``, ``executor="process"``, ``resume_dir=...``.

    Returns:
        ``hmbench.results.Run`` (``results``, ``per_bin``, ``predictions`` DataFrames).
        A run whose jobs failed is returned too, with a warning; their status and error
        are in ``results``.

    Raises:
        HmbenchError: as the command; ``RunFailed`` when the run was interrupted.
    """
    from hmbench import results
    from hmbench.cli import benchmark
    from hmbench.cli.options import given_arguments

    given = dict(options)
    for name, value in (("estimators", estimators), ("datasets", datasets)):
        if value is not None:
            given[name] = value if isinstance(value, str) else ",".join(value)
    ctx, params = _command_params(benchmark.run, given)
    resume_dir = params.pop("resume_dir")
    if resume_dir is None and params["out_dir"] is None:
        params["out_dir"] = benchmark.default_run_dir()
    out_dir = Path(resume_dir or params["out_dir"])
    try:
        if resume_dir is not None:
            benchmark.resume_run(ctx, Path(resume_dir))
        else:
            benchmark.run_new(params, command=["hmbench", "run", *given_arguments(ctx)])
    except RunFailed as exc:
        if results.read_meta(out_dir).get("status") == "interrupted":
            raise
        warnings.warn(f"{exc} ({exc.hint})" if exc.hint else str(exc), stacklevel=2)
    return results.load(out_dir)


def _command_params(command: click.Command, given: dict[str, Any]) -> tuple[click.Context, dict[str, Any]]:
    """``command``'s parameters as its body receives them: ``given`` converted and checked by
    click as the command line's would be, the rest at their defaults.

    Returns a context whose parameter sources say which were given (what ``run`` records).
    """
    ctx = click.Context(command)
    names = [p.name for p in command.params]
    unknown = sorted(set(given) - set(names))
    if unknown:
        raise HmbenchError(f"hmbench.{command.name}() got unknown option(s) {', '.join(unknown)}",
                           hint=f"its options: {', '.join(n for n in names if n)}")
    params: dict[str, Any] = {}
    for param in command.params:
        source = click.core.ParameterSource.COMMANDLINE if param.name in given else \
            click.core.ParameterSource.DEFAULT
        raw = given[param.name] if param.name in given else param.get_default(ctx)
        if (param.multiple or param.nargs == -1) and isinstance(raw, (str, os.PathLike)):
            raw = (raw,)  # one value where the command line takes several
        try:
            params[param.name] = param.process_value(ctx, raw)
        except click.MissingParameter:
            raise HmbenchError(f"hmbench.{command.name}() needs {param.name}=...",
                               hint=f"e.g. hmbench.{command.name}(..., {param.name}=...)") from None
        except click.BadParameter as exc:
            raise HmbenchError(f"hmbench.{command.name}(): {param.name}={raw!r}: {exc.message}",
                               hint="the same values as the command line's option") from None
        ctx.set_parameter_source(param.name, source)
    ctx.params = params
    return ctx, params
