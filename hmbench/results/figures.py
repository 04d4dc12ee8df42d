"""Figures of runs as PNG files, drawn with matplotlib's Agg renderer (no display needed).

Per leaderboard (``board.DatasetGroup``), into one folder:

- ``<slug>-gt-histogram.png``: ground-truth speed histogram (the paper's Figure 2a).
- ``<slug>-flow-mode.png``: mode of the optical-flow magnitude against true speed, with
  the Pearson r (Figure 2b). The flow is computed afresh (``hmbench.flow``) on the test
  pairs, so the run's dataset must still open with the same fingerprint; otherwise the
  figure is skipped with a note. The modes are kept in the run directory
  (``figure-data/<slug>-flow-mode.json``, keyed by dataset fingerprint, protocol, pair
  count and flow method), so ``hmbench report`` after ``hmbench run`` does not compute
  them again.
- ``<slug>-per-bin-mae.png``: mean absolute error per ground-truth bin of every estimator,
  grouped bars with ``± std`` error bars.
- ``<slug>-scatter.png``: prediction against truth, one panel per estimator.

All axes are in degrees per ``Δt`` (the leaderboard's unit) unless labelled otherwise.
"""

from __future__ import annotations

import io
import json
import math
import os
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from hmbench import results
from hmbench.protocol import Protocol
from hmbench.results import Run
from hmbench.results.board import DatasetGroup, dataset_groups
from hmbench.results.leaderboard import FigureRef

#: Test pairs the flow-mode figure uses at most (the first ones, as ``--limit`` picks them).
MAX_FLOW_PAIRS = 1000
FLOW_METHOD = "dis"
#: Folder of a run directory with what figures computed, for the next report of the run.
FIGURE_DATA = "figure-data"
DPI = 110
_FLOW_BATCH = 64
_MISS_COLOUR = "#d62728"


class _Skip(Exception):
    """A figure cannot be drawn; the message says why."""


def write_figures(runs: Sequence[tuple[str | None, Run]], out_dir: Path, report_dir: Path, *,
                  flow_figure: bool = True, max_flow_pairs: int = MAX_FLOW_PAIRS,
                  log: Callable[[str], None] | None = None) -> dict[str, list[FigureRef]]:
    """Draw every figure of ``runs`` into ``out_dir``.

    Args:
        runs: ``(tag, run)`` pairs as for ``leaderboard.markdown_report_runs``; one protocol.
        out_dir: folder for the PNGs; created when the first is written. Files are replaced
            atomically.
        report_dir: folder of the Markdown that embeds them; links are relative to it.
        flow_figure: draw the flow-mode figure (reopens the dataset and computes flow).
        max_flow_pairs: test pairs the flow-mode figure uses at most.
        log: receives one line before slow steps (stderr in the CLI).

    Returns:
        ``FigureRef``s by ``DatasetGroup.slug``, for ``leaderboard.markdown_report(figures=...)``.
    """
    out_dir = Path(out_dir)
    protocol = runs[0][1].protocol
    refs: dict[str, list[FigureRef]] = {}
    for group in dataset_groups([(tag, run.meta) for tag, run in runs]):
        members = [runs[i] for i in group.members]
        table = _predictions(members, group.label)
        per_bin = _per_bin(members, group.label)
        finished = not table.empty  # else the leaderboard says so, and only the flow figure can be drawn
        drawers: list[tuple[str, str, Callable[[], tuple[Figure, str | None]]]] = []
        # Each drawer is bound to this group's data now (partial), not to the loop's variables.
        if finished:
            drawers.append(("gt-histogram", f"Ground-truth head speed of the {group.label} test pairs",
                            partial(_gt_histogram, table, protocol, group.label)))
        if flow_figure:
            drawers.append(("flow-mode", "Mode of the optical-flow magnitude against true head speed",
                            partial(_flow_mode, members[0][1], group, protocol, max_flow_pairs, log)))
        if finished:
            drawers += [
                ("per-bin-mae", "Mean absolute error per ground-truth bin (bars: mean; whiskers: ± std)",
                 partial(_per_bin_bars, per_bin, protocol, group.label)),
                ("scatter", "Prediction against truth, one panel per estimator",
                 partial(_scatter, table, per_bin, protocol)),
            ]
        refs[group.slug] = []
        for suffix, caption, draw in drawers:
            try:
                fig, note = draw()
            except _Skip as skip:
                refs[group.slug].append(FigureRef(caption, None, str(skip)))
                continue
            path = out_dir / f"{group.slug}-{suffix}.png"
            save_png(fig, path)
            refs[group.slug].append(FigureRef(caption, Path(os.path.relpath(path, report_dir)).as_posix(), note))
    return refs


def save_png(fig: Figure, path: Path) -> None:
    """Write ``fig`` as a PNG so that ``path`` holds either its old content or all of the new."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    path.parent.mkdir(parents=True, exist_ok=True)
    results.atomic_write_bytes(path, buf.getvalue())


def _display_name(tag: str | None, estimator: str) -> str:
    return estimator if tag is None else f"{estimator} ({tag})"


def _predictions(members: Sequence[tuple[str | None, Run]], label: str) -> pd.DataFrame:
    """Rows of the group's ok jobs: ``name, pair_id, truth_deg, pred_deg`` (degrees per Δt; pred may be NaN)."""
    frames = []
    for tag, run in members:
        ok = set(run.results.loc[(run.results["dataset"] == label) & (run.results["status"] == "ok"), "estimator"])
        rows = run.predictions[(run.predictions["dataset"] == label) & run.predictions["estimator"].isin(ok)]
        frames.append(pd.DataFrame({
            "name": [_display_name(tag, e) for e in rows["estimator"]],
            "pair_id": rows["pair_id"].to_numpy(),
            "truth_deg": (rows["truth_deg_s"] * rows["dt_s"]).to_numpy(dtype=float),
            "pred_deg": (rows["prediction_deg_s"] * rows["dt_s"]).to_numpy(dtype=float),
        }))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
        columns=["name", "pair_id", "truth_deg", "pred_deg"])


def _per_bin(members: Sequence[tuple[str | None, Run]], label: str) -> pd.DataFrame:
    """The group's per-bin rows with ``name`` and ``wme_deg``, estimators in leaderboard order (by WME)."""
    frames = []
    for tag, run in members:
        rows = run.per_bin[run.per_bin["dataset"] == label].copy()
        wme = run.results[(run.results["dataset"] == label) & (run.results["status"] == "ok")]
        rows = rows.merge(wme[["estimator", "wme_deg", "pearson_r"]], on="estimator", how="left")
        rows["name"] = [_display_name(tag, e) for e in rows["estimator"]]
        frames.append(rows)
    if not frames:
        return pd.DataFrame(columns=["name", "lo_deg", "hi_deg", "count", "mae_deg", "std_deg", "overflow",
                                     "wme_deg", "pearson_r"])
    table = pd.concat(frames, ignore_index=True)
    order = (table.drop_duplicates("name").assign(nan=lambda t: t["wme_deg"].isna())
             .sort_values(["nan", "wme_deg", "name"])["name"].tolist())
    table["rank"] = table["name"].map({n: i for i, n in enumerate(order)})
    return table.sort_values(["rank", "lo_deg"]).reset_index(drop=True)


def _gt_histogram(table: pd.DataFrame, protocol: Protocol, label: str) -> tuple[Figure, str | None]:
    if table.empty:
        raise _Skip("no estimator finished on this dataset, so predictions.csv holds no ground truth for it")
    truth = table[table["name"] == table["name"].iloc[0]]["truth_deg"].to_numpy()
    edges = np.asarray(protocol.bin_edges_deg)
    top = max(float(truth.max()), float(edges[-1])) + 1.0
    fig = Figure(figsize=(6.4, 3.6), layout="constrained")
    ax = fig.subplots()
    ax.hist(truth, bins=list(np.arange(0.0, math.ceil(top) + 1.0, 1.0)), color="#4c72b0", edgecolor="white",
            linewidth=0.3)
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    for e in edges:
        ax.axvline(e, color="0.6", linewidth=0.6, linestyle="--", zorder=0)
    ax.axvspan(edges[-1], math.ceil(top) + 1.0, color="0.9", zorder=-1, label=f"overflow (≥{edges[-1]:g}°, not in WME)")
    ax.set_xlim(0.0, math.ceil(top) + 1.0)
    ax.set_xlabel(f"ground-truth head speed (degrees per Δt = {protocol.frame_step} frames; dashed: bin edges)")
    ax.set_ylabel("pairs per 1° bin (log scale)")
    low = float(np.mean(truth < edges[1])) * 100.0
    ax.set_title(f"{label}: {truth.size} test pairs; {low:.0f}% below {edges[1]:g}° per Δt", fontsize=10)
    ax.legend(loc="upper right", fontsize=8, frameon=False)
    return fig, "Compare the paper's Figure 2(a)."


def _flow_mode(run: Run, group: DatasetGroup, protocol: Protocol, max_pairs: int,
               log: Callable[[str], None] | None) -> tuple[Figure, str | None]:
    limit = max_pairs if group.limit is None else min(group.limit, max_pairs)
    x, y = _flow_modes(run, group, limit, log)
    r = float(np.corrcoef(x, y)[0, 1]) if x.std() > 0 and y.std() > 0 else math.nan

    fig = Figure(figsize=(5.2, 4.2), layout="constrained")
    ax = fig.subplots()
    ax.scatter(x, y, s=6, alpha=0.35, color="#4c72b0", linewidths=0, rasterized=True)
    ax.set_xlabel(f"ground-truth head speed (degrees per Δt = {protocol.frame_step} frames)")
    ax.set_ylabel("mode of flow magnitude (pixels, rounded)")
    r_text = "undefined" if math.isnan(r) else f"{r:.2f}"
    ax.set_title(f"{group.label}: Pearson r = {r_text} over {x.size} test pairs", fontsize=10)
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=-0.5)
    ax.grid(alpha=0.3)
    note = (f"Flow: OpenCV DIS at {protocol.width}×{protocol.height} on the first {x.size} test pairs "
            f"(the paper used Classic+NL and reports r = 0.62 on one of its videos, Figure 2(b)). "
            f"Pearson r = {r_text}.")
    return fig, note


def _flow_modes(run: Run, group: DatasetGroup, limit: int,
                log: Callable[[str], None] | None) -> tuple[np.ndarray, np.ndarray]:
    """(truth degrees per Δt, flow-magnitude mode px) of the first ``limit`` labelled test
    pairs; read from the run directory when an earlier figure of this run computed them."""
    from hmbench import flow

    protocol = run.protocol
    fingerprint = ((run.meta.get("datasets") or {}).get(group.label) or {}).get("fingerprint")
    key = {"dataset": group.label, "fingerprint": fingerprint, "protocol": run.meta.get("protocol"),
           "limit": limit, "flow_method": FLOW_METHOD}
    saved_path = run.path / FIGURE_DATA / f"{group.slug}-flow-mode.json"
    try:
        saved = json.loads(saved_path.read_text())
        if fingerprint is not None and saved["key"] == key:
            return np.asarray(saved["truth_deg"], dtype=float), np.asarray(saved["mode_px"], dtype=float)
    except (OSError, ValueError, KeyError, TypeError):
        pass  # none yet, or unreadable: compute them
    dataset = _reopen(run, group)
    if log is not None:
        log(f"figures: optical flow ({FLOW_METHOD}) on up to {limit} test pairs of {group.label}")
    truth_deg: list[float] = []
    modes: list[np.ndarray] = []
    batch: list[Any] = []

    def flush() -> None:
        flows = flow.pair_flow_batch([p.first for p in batch], [p.second for p in batch], FLOW_METHOD)
        modes.append(flow.flow_magnitude_modes(flows))
        truth_deg.extend(float(p.truth) * float(p.dt) for p in batch)
        batch.clear()

    try:
        for pair in dataset.pairs("test", protocol, limit):
            if pair.truth is not None:
                batch.append(pair)
            if len(batch) == _FLOW_BATCH:
                flush()
        if batch:
            flush()
    except Exception as exc:  # a third-party dataset that fails now: skip the figure, keep the report
        raise _Skip(f"reading the test pairs of {group.label} failed ({type(exc).__name__}: {exc})") from None
    if len(truth_deg) < 2:
        raise _Skip(f"{group.label} yielded fewer than two test pairs with ground truth")
    x = np.asarray(truth_deg)
    y = np.concatenate(modes).astype(float)
    if fingerprint is not None:
        try:
            saved_path.parent.mkdir(exist_ok=True)
            results.atomic_write_text(saved_path, json.dumps({"key": key, "truth_deg": x.tolist(),
                                                              "mode_px": y.tolist()}))
        except OSError:
            pass  # a read-only run directory: the next report computes them again
    return x, y


def _reopen(run: Run, group: DatasetGroup) -> Any:
    """The run's dataset, opened again through its plugin, or ``_Skip`` saying why not."""
    from hmbench import plugins

    info = (run.meta.get("datasets") or {}).get(group.label) or {}
    name = info.get("name")
    if not name:
        raise _Skip(f"{run.path / 'run.json'} does not record which dataset plugin provided {group.label}")
    try:
        dataset = plugins.dataset_registry().get(name).load()(info.get("arg"))
        fingerprint = dataset.fingerprint()
    except Exception as exc:  # not installed here, or broken: the rest of the report still stands
        raise _Skip(f"dataset {group.label} cannot be reopened here ({type(exc).__name__}: {exc})") from None
    if info.get("fingerprint") and fingerprint != info["fingerprint"]:
        raise _Skip(f"dataset {group.label} has changed since the run (fingerprint {fingerprint}, "
                    f"run recorded {info['fingerprint']})")
    return dataset


def _bin_labels(protocol: Protocol, counts: Sequence[int]) -> list[str]:
    return [f"{label}\n({n})" for label, n in zip(protocol.bin_labels()[:-1], counts)]


def _per_bin_bars(per_bin: pd.DataFrame, protocol: Protocol, label: str) -> tuple[Figure, str | None]:
    bins = per_bin[~per_bin["overflow"].astype(bool)]
    if bins.empty:
        raise _Skip("no estimator finished on this dataset")
    names = list(dict.fromkeys(bins["name"]))
    n_bins = len(protocol.bin_edges_deg) - 1
    colours = _colours(len(names))
    width = 0.8 / len(names)
    fig = Figure(figsize=(max(6.4, 0.75 * n_bins + 2.5), 4.2), layout="constrained")
    ax = fig.subplots()
    x = np.arange(n_bins)
    for k, name in enumerate(names):
        rows = bins[bins["name"] == name].sort_values("lo_deg")
        mae = rows["mae_deg"].to_numpy(dtype=float)
        std = rows["std_deg"].to_numpy(dtype=float)
        wme = rows["wme_deg"].iloc[0]
        legend = f"{name} (WME {wme:.1f})" if np.isfinite(wme) else name
        yerr = np.vstack([np.minimum(std, mae), std])  # whiskers never dip below 0
        ax.bar(x + (k - (len(names) - 1) / 2) * width, mae, width, yerr=yerr, color=colours[k], label=legend,
               error_kw={"elinewidth": 0.7, "capsize": 1.5, "ecolor": "0.25"})
    counts = bins[bins["name"] == names[0]].sort_values("lo_deg")["count"].astype(int).tolist()
    ax.set_xticks(x, _bin_labels(protocol, counts), fontsize=8)
    ax.set_xlabel("ground-truth bin, degrees per Δt (pairs)")
    ax.set_ylabel(f"absolute error (degrees per Δt = {protocol.frame_step} frames)")
    ax.set_ylim(bottom=0)
    ax.set_title(f"{label}: per-bin mean absolute error (overflow bin not shown)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, frameon=False, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig, "Empty bins have no bar; legend in leaderboard order."


def _scatter(table: pd.DataFrame, per_bin: pd.DataFrame, protocol: Protocol) -> tuple[Figure, str | None]:
    if table.empty:
        raise _Skip("no estimator finished on this dataset")
    names = list(dict.fromkeys(per_bin["name"])) or list(dict.fromkeys(table["name"]))
    ncols = min(3, len(names))
    nrows = math.ceil(len(names) / ncols)
    fig = Figure(figsize=(3.4 * ncols, 3.3 * nrows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False)).ravel()
    edge = float(protocol.bin_edges_deg[-1])
    lim = min(max(float(table["truth_deg"].max()), edge), 2.0 * edge) * 1.05  # outliers go to the frame
    stats = per_bin.drop_duplicates("name").set_index("name")
    for ax, name in zip(axes, names):
        rows = table[table["name"] == name]
        truth = np.minimum(rows["truth_deg"].to_numpy(), lim * 0.99)
        pred = rows["pred_deg"].to_numpy()
        miss = ~np.isfinite(pred)
        high = np.isfinite(pred) & (pred > lim)
        ok = ~miss & ~high
        ax.plot([0, lim], [0, lim], color="0.5", linewidth=0.8, linestyle="--", zorder=0)
        ax.scatter(truth[ok], pred[ok], s=5, alpha=0.35, color="#4c72b0", linewidths=0, rasterized=True)
        if high.any():
            ax.scatter(truth[high], np.full(high.sum(), lim * 0.99), s=12, marker="^", color="#dd8452",
                       label=f"{high.sum()} above {lim:.0f}°")
        if miss.any():
            ax.scatter(truth[miss], np.zeros(miss.sum()), s=12, marker="x", color=_MISS_COLOUR, linewidths=0.8,
                       label=f"{miss.sum()} no answer (scored 0)")
        if high.any() or miss.any():
            ax.legend(fontsize=7, loc="center right", frameon=False)
        wme = stats["wme_deg"].get(name, math.nan) if not stats.empty else math.nan
        r = stats["pearson_r"].get(name, math.nan) if not stats.empty else math.nan
        title = name + (f"\nWME {wme:.1f}" if np.isfinite(wme) else "") + (f", r = {r:.2f}" if np.isfinite(r) else "")
        ax.set_title(title, fontsize=9)
        ax.set_xlim(0, lim)
        ax.set_ylim(0, lim)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    for ax in axes[len(names):]:
        ax.set_visible(False)
    for i, ax in enumerate(axes[:len(names)]):
        if i + ncols >= len(names):  # the lowest panel of its column
            ax.set_xlabel("truth (degrees per Δt)", fontsize=8)
            ax.xaxis.set_tick_params(labelbottom=True)
    for ax in axes[::ncols]:
        ax.set_ylabel("prediction (degrees per Δt)", fontsize=8)
    return fig, "Dashed: prediction = truth; points beyond the frame are drawn on its edge."


def _colours(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]
