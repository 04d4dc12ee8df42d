"""``hmbench score PREDICTIONS.csv``: predictions made outside hmbench, scored as ``hmbench run`` scores its own."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from hmbench.cli import boards
from hmbench.cli.options import RUN_ONLY, SHARED, Option, dataset_entries, given_arguments, with_options
from hmbench.cli.output import RichReporter, err, progress
from hmbench.cli.report import write_run_figures


def _shared(flag: str, **changes: Any) -> Option:
    """``run``'s option ``flag`` as declared in ``cli/options.py``, with ``changes`` (score's own words)."""
    option = next(o for o in (*SHARED, *RUN_ONLY) if flag in o.flags)
    return Option(*option.decls, **{**option.attrs, **changes})


SCORE_OPTIONS = (
    _shared("--datasets", help="the dataset(s) the predictions are for, NAME[:ARG] as for hmbench run; several "
                               "need a dataset column in the file"),
    _shared("--limit", help="score the first N test pairs only, as hmbench run --limit N does (pairs after them "
                            "count as extra)"),
    _shared("--frame-step", help="Δt in frames the predictions were made with (the paper: 5); it decides which "
                                 "pair an id names"),
    _shared("--resolution", help="WIDTHxHEIGHT of the protocol the run is recorded under (the paper: 128x128)"),
    _shared("--seed", default=0, show_default=True,
            help="seed of the bootstrap intervals (hmbench run's --seed gives the same ones)"),
    _shared("--out", help="a new or empty folder for the run's files  [default: results/score-<timestamp>]"),
    _shared("--overwrite", help="replace the run already in --out: deleted whole once the scores are ready"),
    Option("--name", default=None, metavar="NAME",
           help="the estimator's name in the results, for a file without an estimator column  "
                "[default: the file's name without .csv]"),
)


@click.command()
@click.argument("predictions_csv", metavar="PREDICTIONS.csv",
                type=click.Path(exists=True, dir_okay=False, path_type=Path))
@with_options(SCORE_OPTIONS)
@boards.format_option("table", "the leaderboard")
def score(predictions_csv: Path, name: str | None, format: str, **params: Any) -> None:
    """Score predictions made outside hmbench (another language, another machine) as hmbench run
    scores its own, into a run folder that hmbench report and compare read.

    PREDICTIONS.csv has one row per test pair: pair_id and speed_deg_s (deg/s; empty or NaN
    where the method has no answer), optionally estimator (one job per estimator), dataset,
    dt_s and wx_rad_s, wy_rad_s, wz_rad_s (rad/s, camera frame: x right, y down, z forward).
    The pair ids are those of hmbench export and of run's predictions.csv (see
    docs/score.md). A pair without a row counts as no answer, as NaN does; rows for other
    pairs are ignored; both are reported.

    \b
    Examples:
      hmbench export synthetic --out frames/    # the test pairs, with their pair ids
      hmbench score mine.csv -d synthetic --out results/mine
      hmbench score all-methods.csv -d synthetic --frame-step 10 --limit 500
    """
    from hmbench.engine import external
    from hmbench.files import atomic_write_text
    from hmbench.protocol import from_command_line
    from hmbench.results import folders, leaderboard, read_meta

    ctx = click.get_current_context()
    out_dir = params["out_dir"] or folders.default_run_dir(prefix="score-")
    protocol = from_command_line(params["frame_step"], params["resolution"])
    datasets = dataset_entries(params["datasets"])
    with progress() as bars:
        external.score_file(predictions_csv, datasets, protocol, params["limit"], params["seed"], out_dir, name,
                            command=["hmbench", "score", str(predictions_csv),
                                     *given_arguments(ctx, leave_out=("overwrite", "format"))],
                            reporter=RichReporter(bars), overwrite=params["overwrite"])
    meta = read_meta(out_dir)
    # The flow-mode figure would render the test pairs, which a score never needs (hmbench report draws it).
    if not write_run_figures(out_dir, flow_figure=False):
        atomic_write_text(out_dir / "leaderboard.md", leaderboard.markdown_report(meta))
    boards.show([(None, meta)], format, see_all=f"{out_dir / 'leaderboard.md'}, or hmbench report {out_dir}")
    err.print(f"results: {out_dir / 'run.json'}, {out_dir / 'predictions.csv'}, {out_dir / 'leaderboard.md'}",
              highlight=False)
