"""``hmbench report`` and ``hmbench compare``: leaderboards and comparisons of finished runs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click
from rich.console import Console
from rich.table import Table
from rich.text import Text

from hmbench.cli import boards
from hmbench.cli.output import err, out
from hmbench.errors import HmbenchError


def write_run_figures(out_dir: Path, flow_figure: bool = True) -> bool:
    """Draw a finished run's figures into OUT_DIR/figures and embed them in its leaderboard.md.

    Figures are extras: any failure here is a warning on stderr, never a failed run.
    ``flow_figure``: the flow-mode figure too (it reads the test pairs' frames again).

    Returns:
        True when leaderboard.md was written (with the figures that could be drawn).
    """
    try:
        from hmbench import results
        from hmbench.results import figures, leaderboard

        run_ = results.load(out_dir)
        refs = figures.write_figures([(None, run_)], out_dir / "figures", out_dir, flow_figure=flow_figure,
                                     log=lambda text: err.print(text, highlight=False))
        results.atomic_write_text(out_dir / "leaderboard.md", leaderboard.markdown_report(run_.meta, figures=refs))
        err.print(f"figures: {out_dir / 'figures'}", highlight=False)
        return True
    except Exception as exc:  # noqa: BLE001 - the run itself is saved; figures must not fail it
        err.print(f"[yellow]warning:[/] figures not written: {type(exc).__name__}: {exc}", highlight=False,
                  soft_wrap=True)
        return False


def _run_tags(run_dirs: tuple[Path, ...]) -> list[str]:
    """How a multi-run report names each run: the directory name, or the path where names repeat."""
    names = [d.resolve().name or str(d) for d in run_dirs]
    return [name if names.count(name) == 1 else str(d) for name, d in zip(names, run_dirs)]


@click.command()
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path), metavar="RUN_DIR...")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="write the report here (e.g. reports/NAME.md) instead of stdout")
@click.option("--with-paper", is_flag=True,
              help="end with the paper's Table 1 (its private dataset) as a labelled reference table (--format md)")
@click.option("--figures/--no-figures", "with_figures", default=None,
              help="draw PNG figures into OUT's folder as NAME-figures/ and embed them (--format md)  "
                   "[default: with --out]")
@click.option("--paired/--no-paired", "paired", default=None,
              help="mark whether each row's WME differs from the next row's (a paired bootstrap over the same pairs, "
                   "recorded in run.json)  [default: for runs of several seeds]")
@boards.format_option("md", "the report")
def report(run_dirs: tuple[Path, ...], out_path: Path | None, with_paper: bool, with_figures: bool | None,
           paired: bool | None, format: str) -> None:
    """Write the leaderboard of finished runs: one table per dataset across the runs.

    Markdown by default; --format json or csv for scripts, table for the terminal's table.
    Runs must share one protocol; rows of several runs are named ESTIMATOR (RUN). Without
    --out the report goes to stdout; with --out, figures are drawn beside the Markdown.
    --paired marks which ranks are real (on by default for runs of several seeds).

    \b
    Examples:
      hmbench report results/make-run
      hmbench report results/a results/b --out reports/ab.md --with-paper
      hmbench report results/make-run --format csv > board.csv
      hmbench report results/make-run --paired                # which rows differ from the next
    """
    from hmbench import results
    from hmbench.results import leaderboard

    if with_figures and out_path is None:
        raise HmbenchError("--figures needs --out: the figures are written next to the report",
                           hint="e.g. hmbench report RUN_DIR --out reports/NAME.md")
    if format != "md" and (with_figures or with_paper):
        flag = "--figures" if with_figures else "--with-paper"
        raise HmbenchError(f"{flag} is part of the Markdown report, not of --format {format}",
                           hint=f"drop {flag}, or use --format md")
    runs = [results.load(d) for d in run_dirs]
    leaderboard.require_same_protocol([(r.path / results.RUN_FILE, r.meta) for r in runs])
    tags: list[str | None] = [None] if len(runs) == 1 else list(_run_tags(run_dirs))
    sources = [(tag, _with_comparisons(r) if paired else r.meta) for tag, r in zip(tags, runs)]
    figure_refs = None
    if out_path is not None:
        out_path.parent.mkdir(parents=True, exist_ok=True)
        if format == "md" and with_figures is not False:
            from hmbench.results import figures

            figure_refs = figures.write_figures(list(zip(tags, runs)), out_path.parent / f"{out_path.stem}-figures",
                                                out_path.parent, log=lambda text: err.print(text, highlight=False))
    if format == "md":
        text = leaderboard.markdown_report_runs(sources, with_paper=with_paper, figures=figure_refs, paired=paired)
    elif out_path is None:  # the terminal's table is fitted to its width
        boards.show(sources, format, see_all=f"hmbench report {' '.join(str(d) for d in run_dirs)} --format md",
                    paired=paired)
        return
    else:
        text = boards.text(sources, format, paired=paired)
    if out_path is None:
        click.echo(text, nl=format == "md")
    else:
        results.atomic_write_text(out_path, text)
        err.print(f"wrote {out_path}", highlight=False)


def _with_comparisons(run: Any) -> dict[str, Any]:
    """A run's run.json, with its paired comparisons made now from predictions.csv where it records none
    (a run an older hmbench wrote)."""
    from hmbench.results import paired

    if "comparisons" in run.meta:
        return dict(run.meta)
    seed = run.meta.get("seed")
    return {**run.meta, **paired.run_statistics(run, seed if isinstance(seed, int) else 0)}


@click.command()
@click.argument("base_run", type=click.Path(path_type=Path))
@click.argument("new_run", type=click.Path(path_type=Path))
@click.option("--fail", "fail_specs", multiple=True, metavar="SPEC",
              help="exit 1 when NEW is worse than BASE beyond SPEC: wme:5% (relative), wme:0.5 (degrees per Δt), "
                   "speed:10% (pairs/s drop); repeat or separate with commas")
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def compare(base_run: Path, new_run: Path, fail_specs: tuple[str, ...], as_json: bool) -> None:
    """Per-estimator change in WME and speed from BASE_RUN to NEW_RUN.

    Refuses runs that scored different pairs (protocol, dataset fingerprint, --limit); warns
    when machines, thread counts or library versions differ, since timings then do not
    compare. Each job ok in both runs gets a paired test of its WME change: the 95% interval
    of new minus base from a bootstrap over the same pairs, and whether it excludes 0. With
    --fail it exits 1 on a regression beyond the thresholds (for CI).

    \b
    Examples:
      hmbench compare results/before results/after
      hmbench compare results/before results/after --fail wme:5%,speed:20%
    """
    from hmbench import results
    from hmbench.results import compare as compare_mod

    thresholds = compare_mod.parse_fail(fail_specs)
    comparison = compare_mod.compare_runs(results.load(base_run), results.load(new_run), thresholds)
    for warning in comparison.warnings:
        err.print(f"[yellow]warning:[/] {warning}", highlight=False, soft_wrap=True)
    if as_json:
        click.echo(json.dumps({"base": str(base_run), "new": str(new_run), "warnings": comparison.warnings,
                               "thresholds": [str(t) for t in thresholds],
                               "rows": [r.to_dict() for r in comparison.rows]}, indent=2))
    else:
        wide = out if out.is_terminal else Console(width=160)  # a pipe or file gets every column unwrapped
        wide.print(_comparison_table(comparison, base_run, new_run))
    bad = comparison.regressions
    if bad:
        raise compare_mod.Regression(
            f"{len(bad)} regression(s) beyond --fail {', '.join(str(t) for t in thresholds)}: "
            + "; ".join(f"{r.estimator} on {r.dataset}: {', '.join(r.regressions)}" for r in bad),
            hint=f"compared {new_run} against {base_run}")
    if thresholds:
        err.print(f"[green]no regression[/] beyond {', '.join(str(t) for t in thresholds)}", highlight=False)


def _comparison_table(comparison: Any, base_run: Path, new_run: Path) -> Table:
    def num(value: float, fmt: str) -> str:
        return format(value, fmt) if value == value and abs(value) != float("inf") else "–"

    table = Table(title=Text(f"{new_run} against {base_run}: WME in degrees per Δt, speed in pairs/s"), caption=Text(
        "Δ WME 95% CI: paired bootstrap over the same test pairs, stratified by bin; paired: differs where it "
        "excludes 0"), caption_justify="left")
    for col in ("dataset", "estimator", "WME base", "WME new", "Δ WME", "Δ WME 95% CI", "paired", "Δ WME %",
                "pairs/s base", "pairs/s new", "Δ pairs/s %", "verdict"):
        table.add_column(Text(col), justify="left" if col in ("dataset", "estimator", "verdict") else "right")
    for r in comparison.rows:
        if r.base_status is None or r.new_status is None:
            verdict = f"only in base ({r.base_status})" if r.new_status is None else f"only in new ({r.new_status})"
        elif r.base_status != "ok" or r.new_status != "ok":
            verdict = f"{r.base_status} -> {r.new_status}"
        else:
            verdict = "ok"
        if r.regressions:
            verdict = "REGRESSION"
        lo, hi = r.wme_change_ci95_deg
        ci = "–" if lo != lo else f"[{lo:+.2f}, {hi:+.2f}]"
        change = "–" if r.differs is None else ("differs" if r.differs else "within noise")
        table.add_row(*(Text(c) for c in (
            r.dataset, r.estimator, num(r.base_wme_deg, ".2f"), num(r.new_wme_deg, ".2f"),
            num(r.wme_change_deg, "+.2f"), ci, change, num(r.wme_change_pct, "+.1f"), num(r.base_pairs_per_s, ".0f"),
            num(r.new_pairs_per_s, ".0f"), num(r.speed_change_pct, "+.1f"), verdict)))
    return table
