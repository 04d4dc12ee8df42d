"""The Python API: ``hmbench.predict`` and ``hmbench.run``, for notebooks and scripts.

Each takes the keyword arguments its command takes, named as the command's flags
(``--out`` is ``out=``, ``--frame-step`` is ``frame_step=``, ``--option`` is ``option=``,
``--resume`` is ``resume=``), and runs the command's own body, so the options are parsed,
checked and defaulted exactly as on the command line (click's own conversion of each
parameter, without a command line). An unknown keyword gets "did you mean"; an error's
hint is in its message; ``quiet=True`` keeps the terminal silent. Imported lazily by
``hmbench.__getattr__``: ``import hmbench`` stays light.
"""

from __future__ import annotations

import difflib
import os
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from hmbench.errors import HmbenchError, RunFailed

if TYPE_CHECKING:
    import pandas as pd

    from hmbench.results.store import Run

PathLike = str | os.PathLike[str]


def predict(path: PathLike | Sequence[PathLike], estimator: str, *, quiet: bool = False,
            **options: Any) -> pd.DataFrame:
    """Head speed of every pair of ``path`` (one or several sources) by ``estimator``.

    Args:
        path: what ``hmbench predict PATH`` reads: a video file, a folder of frames, a
            recording directory, a GoPro MP4, or ``"NAME:ARG"``.
        estimator: a registered estimator's name (``"kornia-rotation"``).
        quiet: print nothing (no progress, no summary line).
        **options: ``hmbench predict``'s options by flag name, e.g. ``hfov=118``,
            ``camera="camera.json"``, ``fps=30``, ``frame_step=5``, ``stride=1``,
            ``resolution="128x128"``, ``weights=...``, ``train_on="synthetic"``,
            ``executor="process"``, ``workers=2``, ``limit=100``, ``out="speeds.csv"``,
            ``plot="speeds.png"``.

    Returns:
        A pandas DataFrame with the CSV's columns, one row per pair.

    Raises:
        HmbenchError: as the command, with the hint in the message (an unknown option
            names the closest valid one).
    """
    from hmbench.cli import predict as cli_predict
    from hmbench.cli.options import given_names

    paths = [path] if isinstance(path, (str, os.PathLike)) else list(path)
    with _as_api(quiet):
        ctx, params = _command_params(cli_predict.predict, {"paths": [str(p) for p in paths], "estimator": estimator,
                                                            **options})
        frame = cli_predict.predict_rows(params, keep=True, given=given_names(ctx))
    assert frame is not None
    return frame


def run(estimators: str | Sequence[str] | None = None, datasets: str | Sequence[str] | None = None, *,
        quiet: bool = False, **options: Any) -> Run | None:
    """``hmbench run`` from Python; returns the run as ``hmbench.results.load`` reads it.

    Args:
        estimators, datasets: names (a comma-separated string or a list); None: the
            command's defaults (all estimators, on the default dataset).
        quiet: print nothing (no progress, no leaderboard).
        **options: ``hmbench run``'s options by flag name, e.g. ``limit=200``,
            ``out="results/demo"``, ``overwrite=True``, ``executor="process"``,
            ``option=["kornia-rotation.grid_step_px=8"]``, ``resume="results/demo"``,
            ``dry_run=True``, ``seeds=[0, 1, 2]`` (or ``"0,1,2"``), ``ensemble=True``.

    Returns:
        ``hmbench.results.Run`` (``results``, ``per_bin``, ``predictions`` DataFrames);
        None for ``dry_run=True``, which prints the plan and runs nothing. A run whose
        jobs failed is returned too, with a warning; their status and error are in
        ``results``.

    Raises:
        HmbenchError: as the command, with the hint in the message (``out=`` that holds a
            run, an unknown option); ``RunFailed`` when the run was interrupted.
    """
    from hmbench import results
    from hmbench.cli import benchmark

    given = dict(options)
    if isinstance(given.get("seeds"), (list, tuple)):  # --seeds S1,S2,... as Python gives it
        given["seeds"] = ",".join(str(s) for s in given["seeds"])
    for name, value in (("estimators", estimators), ("datasets", datasets)):
        if value is not None:
            given[name] = value if isinstance(value, str) else ",".join(value)
    with _as_api(quiet):
        ctx, params = _command_params(benchmark.run, given)
        resume_dir = params.pop("resume_dir")
        try:
            if resume_dir is not None:
                run_dir: Path | None = benchmark.resume_run(ctx, Path(resume_dir))
            else:
                run_dir = benchmark.run_new(params, command=["hmbench", "run", *benchmark.recorded_arguments(ctx)])
        except RunFailed as exc:
            if exc.run_dir is None or results.read_meta(exc.run_dir).get("status") == "interrupted":
                raise
            warnings.warn(f"{exc} ({exc.hint})" if exc.hint else str(exc), stacklevel=3)
            run_dir = exc.run_dir
        return None if run_dir is None else results.load(run_dir)


@contextmanager
def _as_api(quiet: bool) -> Iterator[None]:
    """The commands' bodies as Python calls: errors with their hint in the message; output off when ``quiet``."""
    from hmbench.cli.output import quiet as silenced

    try:
        with silenced(quiet):
            yield
    except HmbenchError as exc:
        raise exc.with_hint() from exc.__cause__


def keyword_names(command: click.Command) -> dict[str, click.Parameter]:
    """``command``'s parameters by their Python keyword: an option's long flag (``--frame-step``:
    ``frame_step``), an argument's name."""
    names: dict[str, click.Parameter] = {}
    for param in command.params:
        flags = [o for o in param.opts if o.startswith("--")] if isinstance(param, click.Option) else []
        keyword = flags[0][2:].replace("-", "_") if flags else param.name
        assert keyword is not None
        names[keyword] = param
    return names


def _command_params(command: click.Command, given: dict[str, Any]) -> tuple[click.Context, dict[str, Any]]:
    """``command``'s parameters as its body receives them: ``given`` (by keyword name, see
    ``keyword_names``) converted and checked by click as the command line's would be, the
    rest at their defaults.

    Returns a context whose parameter sources say which were given (what ``run`` records).
    """
    ctx = click.Context(command)
    by_keyword = keyword_names(command)
    by_name = {p.name: p for p in command.params if p.name}
    values: dict[str, Any] = {}  # parameter name -> what the caller gave
    unknown = []
    for keyword, value in given.items():
        if keyword in by_keyword:
            param = by_keyword[keyword]
        elif keyword in by_name:  # the parameter's own name (out_dir=...), as earlier versions took it
            param = by_name[keyword]
            public = next(k for k, p in by_keyword.items() if p is param)
            warnings.warn(f"hmbench.{command.name}({keyword}=...) is now {public}=...", DeprecationWarning,
                          stacklevel=4)
        else:
            unknown.append(keyword)
            continue
        assert param.name is not None
        values[param.name] = value
    if unknown:
        close = [m for k in unknown for m in difflib.get_close_matches(k, list(by_keyword), n=1)]
        guess = f"did you mean {', '.join(f'{m}=' for m in close)}? " if close else ""
        raise HmbenchError(f"hmbench.{command.name}() got unknown option(s) {', '.join(sorted(unknown))}",
                           hint=f"{guess}its options: {', '.join(sorted(by_keyword))}")
    params: dict[str, Any] = {}
    for param in command.params:
        assert param.name is not None
        source = click.core.ParameterSource.COMMANDLINE if param.name in values else \
            click.core.ParameterSource.DEFAULT
        raw = values[param.name] if param.name in values else param.get_default(ctx)
        if (param.multiple or param.nargs == -1) and isinstance(raw, (str, os.PathLike)):
            raw = (raw,)  # one value where the command line takes several
        keyword = next(k for k, p in by_keyword.items() if p is param)
        try:
            params[param.name] = param.process_value(ctx, raw)
        except click.MissingParameter:
            raise HmbenchError(f"hmbench.{command.name}() needs {keyword}=...",
                               hint=f"e.g. hmbench.{command.name}(..., {keyword}=...)") from None
        except click.BadParameter as exc:
            raise HmbenchError(f"hmbench.{command.name}(): {keyword}={raw!r}: {exc.message}",
                               hint="the same values as the command line's option") from None
        ctx.set_parameter_source(param.name, source)
    ctx.params = params
    return ctx, params
