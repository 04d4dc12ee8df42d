"""``hmbench predict PATH... --estimator NAME``: head speed of the user's own footage, as CSV.

The command takes ``run``'s shared options (declared once in ``cli.options``: protocol, seed,
device, ``--option``, ``--train-on``, ``--weights``, executors, plugins' run options) and
builds the same ``RunPlan`` with ``cli.options.make_plan``; ``prediction`` does the work. Rows are
streamed to stdout, or to a temporary file beside ``--out`` that is renamed into place
only when every pair is done, so a failure leaves no half-written CSV. ``hmbench.predict``
(``hmbench.api``) runs the same body from Python.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path
from typing import IO, Any

import click
import pandas as pd

from hmbench import files
from hmbench.cli.options import RUN_ONLY, RUN_OPTIONS, SHARED, Option, given_names, make_plan, warn, with_options
from hmbench.cli.output import RichReporter, err, progress
from hmbench.results import gcsv

#: Options that change only how an estimator trains: predict takes them to find a training
#: that ``hmbench train`` cached (``--train-on``), but its help leaves them out.
_TRAINING_FLAGS = ("--profile",)
#: ``run``'s options that predict takes, in its own words where they mean something else here.
_REWORDED = {
    "--limit": "at most N pairs per source (with --train-on: also the --limit the training used)",
    "--seed": "seed of a learned estimator (with --train-on: the --seed the training used)  [default: 0]",
    "--frame-step": "Δt: frames between a pair's two frames",
    "--train-on": "for a learned estimator without --weights: the state `hmbench train NAME --datasets DATASET` "
                  "cached (trained first when there is none); give the same training options as then "
                  "(--seed, --limit, --profile, --speed-loss, --natural-share, ...: see `hmbench train --help`)",
}
_FROM_SHARED = tuple(o for o in SHARED if not {"--datasets", "--seeds"} & set(o.flags))  # one model, one seed
_FROM_RUN = tuple(o for o in RUN_ONLY if o.flags[0] in
                  ("--weights", "--batch-size", "--executor", "--workers", "--scheduler", "--retries", "--shard-size"))
#: Where run trains by default: the example a learned estimator's error gives for --train-on.
_DEFAULT_DATASETS = ",".join(next(o for o in SHARED if "--datasets" in o.flags).attrs["default"])


def _in_predicts_words(option: Option) -> Option:
    """``option`` as predict lists it: reworded where it means something else here, hidden where it only trains."""
    attrs = dict(option.attrs)
    if option.flags[0] in _REWORDED:
        attrs["help"] = _REWORDED[option.flags[0]]
    if option.flags[0] in _TRAINING_FLAGS:
        attrs["hidden"] = True
    return Option(*option.decls, **attrs)


_PREDICT_ONLY = (
    Option("--estimator", "-e", required=True, metavar="NAME", help="the estimator to run (see hmbench list)"),
    Option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), default=None, metavar="FILE.csv",
           help="write the CSV here, atomically  [default: stdout]"),
    Option("--plot", type=click.Path(dir_okay=False, path_type=Path), default=None, metavar="FILE.png",
           help="also draw head speed over time (with the sensor's truth, where there is one)"),
    Option("--camera", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
           metavar="camera.json", help="intrinsics: width, height and fx, fy, cx, cy (or hfov_deg); over the "
                                       "source's own"),
    Option("--hfov", type=click.FloatRange(0, 180, min_open=True, max_open=True), default=None, metavar="DEG",
           help="horizontal field of view of a centred pinhole camera; over the source's own"),
    Option("--fps", type=click.FloatRange(0, min_open=True), default=None, metavar="N",
           help="frame rate of a folder of frames that has no frames.csv"),
    Option("--stride", type=click.IntRange(min=1), default=1, show_default=True, metavar="N",
           help="frames between the first frames of consecutive pairs (1: every frame starts a pair)"),
    Option("--format", "output_format", type=click.Choice(["csv", "gcsv"]), default="csv", show_default=True,
           help="csv: one row per pair; gcsv: Gyroflow's IMU log of the estimated angular velocity, one per video "
                "(frame step 1; see docs/gyroflow.md)"),
    Option("--lens-profile", "lens_profile", default=None, metavar="FILE",
           help="a Gyroflow lens profile (.json, or a name from hmbench's copy of the database): frames are "
                "undistorted with it, over the one found from the file's metadata; 'none': no profile"),
)
#: Plugins' run options, less any that would take one of predict's own flags or keywords (a
#: plugin's ``camera`` keyword would swallow predict's --camera); training-only ones hidden.
_OWN_FLAGS = {f for opt in _PREDICT_ONLY for f in opt.flags}
_OWN_KEYWORDS = {click.Option(list(opt.decls), **opt.attrs).name for opt in _PREDICT_ONLY}
_PLUGIN_OPTIONS = [o for o in RUN_OPTIONS if o.flag not in _OWN_FLAGS and o.keyword not in _OWN_KEYWORDS]


@click.command("predict")
@click.argument("paths", nargs=-1, required=True, metavar="PATH...")
@with_options(_PREDICT_ONLY)
@with_options(_in_predicts_words(o) for o in _FROM_RUN)
@with_options(_in_predicts_words(o) for o in _FROM_SHARED)
@with_options(_PLUGIN_OPTIONS, hide_training=True)
def predict(**params: Any) -> None:
    """Estimate head speed for every pair of your own footage: no IMU needed.

    PATH is a video file, a folder of frames (with frames.csv, or --fps), a recording
    directory, a GoPro MP4, or NAME:ARG for a dataset; several PATHs give one CSV. One row
    per pair: source, pair_id, t0_s, t1_s, speed_deg_s, the angular velocity where the
    estimator gives it (wx_rad_s, wy_rad_s, wz_rad_s; camera axes: x right, y down, z
    forward), truth_deg_s where the source has a sensor, then the estimator and the
    resolution. Pairs are --frame-step frames apart, one every --stride frames. Estimators
    that need a camera take it from --camera, --hfov or the source's own intrinsics.

    \b
    Examples:
      hmbench predict clip.mp4 -e kornia-rotation --hfov 90 --out speeds.csv --plot speeds.png
      hmbench predict frames/ --fps 30 -e homography --camera camera.json
      hmbench predict gopro.mp4 -e vgg-flow --train-on synthetic
    """
    predict_rows(params, keep=False, given=given_names(click.get_current_context()))


def predict_rows(params: dict[str, Any], keep: bool, given: frozenset[str] = frozenset()) -> pd.DataFrame | None:
    """The body of ``hmbench predict`` and ``hmbench.predict``, ``params`` as the command's (consumed).

    ``keep``: return the rows as a DataFrame, and write a CSV only to ``out`` (never stdout).
    ``given``: the parameters the user gave (not defaults): a gcsv takes ``frame_step`` 1
    unless it was given.
    """
    from hmbench import plugins
    from hmbench.engine import executors, prediction
    from hmbench.engine.plan import check_shard_size

    paths, name = params.pop("paths"), params.pop("estimator")
    out_path, plot = params.pop("out"), params.pop("plot")
    camera = params.pop("camera")
    output_format, lens_profile = params.pop("output_format"), params.pop("lens_profile")
    if lens_profile is not None and Path(lens_profile).expanduser().is_file():
        lens_profile = Path(lens_profile).expanduser().resolve()
    query = {key: str(value) for key, value in (("intrinsics", camera and Path(camera).resolve()),
                                                ("hfov", params.pop("hfov")), ("fps", params.pop("fps")),
                                                ("lens_profile", lens_profile))
             if value is not None}
    stride = params.pop("stride")
    as_gcsv = output_format == "gcsv"
    if as_gcsv:  # a gyro log holds one rate per frame interval
        params["frame_step"] = params["frame_step"] if "frame_step" in given else 1
        gcsv.check_protocol(params["frame_step"], stride)
    entry = plugins.estimator_registry().get(name)
    registry = plugins.dataset_registry()
    sources = [prediction.open_source(str(p), registry, query) for p in paths]
    executor, workers, scheduler = params.pop("executor"), params.pop("workers"), params.pop("scheduler")
    run_fields = {key: params.pop(key) for key in ("batch_size", "retries", "shard_size")}
    plan = make_plan(params, [entry], datasets=[(s.entry, s.arg) for s in sources], out_dir=Path("."),
                 executor=executor, workers=workers, scheduler=scheduler, **run_fields)
    check_shard_size(plan)
    checked = prediction.check(plan, sources)  # everything named, opened and checked before the CSV
    warn(checked)
    train_hint = (f"give --weights PATH (a checkpoint), or --train-on DATASET to use the state `hmbench train "
                  f"{name} --datasets DATASET` cached (it trains first when nothing is), e.g. --train-on "
                  f"{_DEFAULT_DATASETS}")
    kept: list[pd.DataFrame] | None = [] if keep or plot or as_gcsv else None
    with executors.create(executor, workers, scheduler) as pool, \
            _CsvOut(None if as_gcsv else out_path, to_stdout=not (keep or as_gcsv)) as csv, progress() as bars:
        def write(frame: pd.DataFrame) -> None:
            csv.write(frame)
            if kept is not None:
                kept.append(frame)

        def header(columns: list[str]) -> None:
            if as_gcsv:  # before any pair is estimated
                gcsv.check_columns(columns, name)
            csv.set_header(columns)

        n = prediction.predict(plan, sources, write, header=header, stride=stride,
                               reporter=RichReporter(bars), executor=pool, train_hint=train_hint, checked=checked)
    frame = pd.concat(kept, ignore_index=True) if kept else pd.DataFrame(columns=csv.columns)
    if as_gcsv:
        written_logs = gcsv.write_logs(frame, name, sources, out_path)
    if plot is not None:
        from hmbench.results import predict_figure

        plot.parent.mkdir(parents=True, exist_ok=True)
        predict_figure.write_plot(frame, name, plot)
    written = [str(p) for p in (out_path, plot) if p is not None] or ([] if keep else ["stdout"])
    if as_gcsv:
        written = [*written_logs, *([str(plot)] if plot is not None else [])]
    err.print(f"hmbench predict: {n} pairs of {len(sources)} source(s) with {name}"
              + (f" -> {', '.join(written)}" if written else ""), highlight=False)
    return frame if keep else None


class _CsvOut:
    """CSV rows to ``path`` through a temporary file beside it, renamed into place on success
    (removed on failure); or to stdout when ``path`` is None and ``to_stdout``; else nowhere."""

    def __init__(self, path: Path | None, to_stdout: bool):
        self.path, self.to_stdout = path, to_stdout
        self.columns: list[str] = []
        self._file: IO[str] | None = None
        self._tmp: str | None = None
        self._started = False

    def __enter__(self) -> _CsvOut:
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, self._tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
            self._file = os.fdopen(fd, "w", newline="", encoding="utf-8")
        elif self.to_stdout:
            self._file = sys.stdout
        return self

    def set_header(self, columns: list[str]) -> None:
        self.columns = list(columns)

    def write(self, frame: pd.DataFrame) -> None:
        if self._file is not None:
            frame.to_csv(self._file, header=not self._started, index=False, lineterminator="\n")
            self._started = True

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        if self._file is None:
            return
        if not self._started and exc_type is None:  # no pairs: the header alone
            pd.DataFrame(columns=self.columns).to_csv(self._file, index=False, lineterminator="\n")
        self._file.flush()
        if self._tmp is None:
            return
        try:
            os.fsync(self._file.fileno())
        finally:
            self._file.close()
        if exc_type is None and self.path is not None:
            os.chmod(self._tmp, 0o666 & ~files.umask())  # mkstemp makes 0600; results are for sharing
            os.replace(self._tmp, self.path)
        else:
            Path(self._tmp).unlink(missing_ok=True)
